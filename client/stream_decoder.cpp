#include "client/stream_decoder.h"

#include <algorithm>

#include <fmt/format.h>

#include "anim/local_to_model.h"
#include "anim/palette.h"

namespace posecast::client {

bool AvatarView::rebuild_from_locals() {
  if (!anim::LocalToModelJob{.parents = parents, .locals = locals, .models = node_models}.Run()) return false;
  for (std::size_t j = 0; j < joint_nodes.size(); ++j) joint_models[j] = node_models[std::size_t(joint_nodes[j])];
  has_joint_models = true;
  return anim::PaletteJob{.models = node_models, .joint_nodes = joint_nodes, .inverse_binds = inverse_binds,
                          .palette = palette}.Run();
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
    for (std::size_t j = 0; j < s.joints.size(); ++j) {
      v.joint_nodes.push_back(int32_t(s.joints[j].node));
      v.joint_indices.push_back(int32_t(j));
      v.inverse_binds.push_back(s.joints[j].inverse_bind);
    }
    v.locals.resize(s.nodes.size());
    v.matrices.resize(s.nodes.size());
    v.node_models.resize(s.nodes.size());
    v.joint_models.resize(s.joints.size());
    v.palette.resize(s.joints.size());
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
  bool derived = true;
  if (d->space == proto::Space::kLocal) {
    if (d->encoding == proto::Encoding::kMat43F32)
      for (std::size_t i = 0; i < d->count; ++i) v->locals[i] = anim::decompose(v->matrices[i]);
    derived = v->rebuild_from_locals();
  } else if (d->space == proto::Space::kModel) {
    std::copy_n(v->matrices.begin(), d->count, v->joint_models.begin());
    v->has_joint_models = true;
    derived = anim::PaletteJob{.models = v->joint_models, .joint_nodes = v->joint_indices,
                               .inverse_binds = v->inverse_binds, .palette = v->palette}.Run();
  } else {
    std::copy_n(v->matrices.begin(), d->count, v->palette.begin());
    v->has_joint_models = false;
  }
  if (!derived)
    return ClientFail(ClientError{ClientErrorCode::kProtocol,
                                  fmt::format("avatar {}: its SKELETON does not describe a hierarchy", h->avatar_id)});
  return DecodedFrame{v, *d};
}

}  // namespace posecast::client
