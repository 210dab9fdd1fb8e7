#pragma once
// LocalReference: the same glTF the server plays, sampled here, to check a
// stream against (verify --against) and to fit views to a whole clip.
#include <string>

#include <tl/expected.hpp>

#include "anim/gltf_import.h"
#include "anim/pose.h"
#include "proto/skeleton_message.h"

namespace posecast::client {

class LocalReference {
 public:
  static tl::expected<LocalReference, std::string> load(const std::string& path, int skin = 0);

  // Checks that the file's skin evaluates the same nodes as the stream's SKELETON.
  tl::expected<void, std::string> matches(const proto::SkeletonMessage& s) const;
  // Samples clip `clip` at clip-local `time` (already wrapped by the server).
  const anim::SkeletonPose& sample(int clip, float time);
  const anim::Skeleton& skeleton() const { return asset_.skins[skin_].skeleton; }
  const anim::SkinAsset& skin() const { return asset_.skins[skin_]; }
  const anim::GltfAsset& asset() const { return asset_; }
  std::size_t clip_count() const { return skin().clips.size(); }

 private:
  anim::GltfAsset asset_;
  int skin_ = 0;
  anim::Clip rest_;  // for files without animation
  anim::SkeletonPose pose_;
};

}  // namespace posecast::client
