#include "client/local_reference.h"

#include <fmt/format.h>

#include "anim/blending.h"
#include "anim/local_to_model.h"
#include "anim/palette.h"
#include "anim/root_motion.h"
#include "anim/sampling.h"

namespace posecast::client {

tl::expected<LocalReference, std::string> LocalReference::load(const std::string& path, int skin) {
  auto asset = anim::import_gltf_file(path);
  if (!asset) return tl::unexpected(asset.error().message);
  if (skin < 0 || std::size_t(skin) >= asset->skins.size())
    return tl::unexpected(fmt::format("{}: skin {} out of range ({} skins)", path, skin, asset->skins.size()));
  LocalReference r;
  r.asset_ = std::move(*asset);
  r.skin_ = skin;
  const anim::Skeleton& sk = r.skeleton();
  r.rest_ = anim::build_rest_clip(sk.rest_pose);
  r.pose_ = anim::SkeletonPose(sk);
  r.additive_.resize(r.clip_count());
  r.scratch_ = anim::MixerScratch(sk.node_count());
  return r;
}

tl::expected<void, std::string> LocalReference::matches(const proto::SkeletonMessage& s) const {
  const anim::Skeleton& sk = skeleton();
  if (s.nodes.size() != sk.node_count() || s.joints.size() != sk.joint_count())
    return tl::unexpected(fmt::format("stream avatar \"{}\" has {} nodes / {} joints, the file {} / {}", s.avatar_name,
                                      s.nodes.size(), s.joints.size(), sk.node_count(), sk.joint_count()));
  for (std::size_t i = 0; i < sk.node_count(); ++i)
    if (s.nodes[i].parent != sk.parents[i] || s.nodes[i].gltf_node != sk.gltf_nodes[i])
      return tl::unexpected(fmt::format("stream avatar \"{}\": node {} differs from the file", s.avatar_name, i));
  return {};
}

const anim::SkeletonPose& LocalReference::sample(int clip, float time, bool in_place) {
  const auto& clips = skin().clips;
  const anim::Clip& c = clip >= 0 && std::size_t(clip) < clips.size() ? clips[clip] : rest_;
  anim::update_pose(skeleton(), c, time, pose_);
  const int root = anim::root_motion_node(skeleton());
  if (in_place && root >= 0) {
    pose_.locals[std::size_t(root)] = anim::make_in_place(pose_.locals[std::size_t(root)]);
    (void)update_models();  // the skeleton's own sizes: cannot fail
  }
  return pose_;
}

}  // namespace posecast::client

namespace posecast::client {

const anim::Clip& LocalReference::clip(int clip, bool additive) {
  const auto& clips = skin().clips;
  if (clip < 0 || std::size_t(clip) >= clips.size()) return rest_;
  if (!additive) return clips[std::size_t(clip)];
  auto& built = additive_[std::size_t(clip)];
  if (!built) {
    const anim::Clip& c = clips[std::size_t(clip)];
    anim::SamplingContext context(c.node_count());
    std::vector<anim::Transform> first(c.node_count());
    (void)anim::SamplingJob{.clip = &c, .time = 0, .context = &context, .output = first}.Run();
    built = std::make_unique<const anim::Clip>(anim::make_additive_clip(c, first));
  }
  return *built;
}

bool LocalReference::evaluate(anim::Mixer& mixer, const anim::SkeletonPose*& out, bool in_place) {
  if (!mixer.evaluate(pose_.locals, scratch_)) return false;
  const int root = anim::root_motion_node(skeleton());
  if (in_place && root >= 0) pose_.locals[std::size_t(root)] = anim::make_in_place(pose_.locals[std::size_t(root)]);
  if (!update_models()) return false;
  out = &pose_;
  return true;
}

bool LocalReference::update_models() {
  const anim::Skeleton& sk = skeleton();
  const anim::LocalToModelJob l2m{.parents = sk.parents, .locals = pose_.locals, .models = pose_.models};
  const anim::PaletteJob palette{.models = pose_.models, .joint_nodes = sk.joint_nodes, .inverse_binds = sk.inverse_binds,
                                 .palette = pose_.palette};
  return l2m.Run() && palette.Run();
}

}  // namespace posecast::client
