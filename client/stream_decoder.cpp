#include "client/stream_decoder.h"

#include <fmt/format.h>

#include "anim/local_to_model.h"

namespace posecast::client {

void AvatarView::rebuild_from_locals() {
  const std::size_t n = skeleton.nodes.size();
  std::vector<anim::Mat34> node_models(n);
  anim::LocalToModelJob{.parents = parents, .locals = locals, .models = node_models}.Run();
  models.resize(skeleton.joints.size());
  palette.resize(skeleton.joints.size());
  for (std::size_t j = 0; j < skeleton.joints.size(); ++j) {
    models[j] = node_models[skeleton.joints[j].node];
    palette[j] = anim::multiply(models[j], skeleton.joints[j].inverse_bind);
  }
}

AvatarView* StreamDecoder::find(uint32_t id) {
  auto it = avatars_.find(id);
  return it == avatars_.end() ? nullptr : &it->second;
}

const AvatarView* StreamDecoder::find(uint32_t id) const {
  auto it = avatars_.find(id);
  return it == avatars_.end() ? nullptr : &it->second;
}

ClientResult<std::optional<DecodedFrame>> StreamDecoder::handle(const Message& m) {
  if (m.type == proto::MessageType::kSkeleton) {
    proto::SkeletonMessage s;
    if (auto r = proto::decode(m.body, s); !r) return ClientFail(protocol_error("bad SKELETON", r.error()));
    AvatarView& v = avatars_[s.avatar_id];
    v = AvatarView{};
    v.layout = proto::PoseLayout::from(s);
    for (const auto& n : s.nodes) v.parents.push_back(n.parent);
    v.locals.resize(s.nodes.size());
    v.matrices.resize(s.nodes.size());
    v.skeleton = std::move(s);
    return std::nullopt;
  }
  if (m.type != proto::MessageType::kPose) return std::nullopt;
  auto h = proto::decode_pose_header(m.body);
  if (!h) return ClientFail(protocol_error("bad POSE header", h.error()));
  AvatarView* v = find(h->avatar_id);
  if (!v) return ClientFail(ClientError{ClientErrorCode::kProtocol, fmt::format("POSE for avatar {} before its SKELETON", h->avatar_id)});
  auto d = proto::decode_pose(v->layout, m.body, {v->locals, v->matrices});
  if (!d) return ClientFail(protocol_error(fmt::format("bad POSE for avatar {}", h->avatar_id), d.error()));
  v->last = *d;
  v->has_frame = true;
  if (d->space == proto::Space::kLocal) {
    if (d->encoding == proto::Encoding::kMat43F32)
      for (std::size_t i = 0; i < d->count; ++i) v->locals[i] = anim::decompose(v->matrices[i]);
    v->rebuild_from_locals();
  } else if (d->space == proto::Space::kModel) {
    v->models.assign(v->matrices.begin(), v->matrices.begin() + d->count);
    v->palette.resize(d->count);
    for (std::size_t j = 0; j < d->count; ++j) v->palette[j] = anim::multiply(v->models[j], v->skeleton.joints[j].inverse_bind);
  } else {
    v->palette.assign(v->matrices.begin(), v->matrices.begin() + d->count);
    v->models.clear();
  }
  return DecodedFrame{v, *d};
}

}  // namespace posecast::client
