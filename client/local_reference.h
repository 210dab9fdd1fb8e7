#pragma once
// LocalReference: the same glTF the server plays, sampled here, to check a
// stream against (verify --against) and to fit views to a whole clip.
#include <memory>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/gltf_import.h"
#include "anim/mixer.h"
#include "anim/pose.h"
#include "proto/skeleton_message.h"

namespace posecast::client {

class LocalReference {
 public:
  static tl::expected<LocalReference, std::string> load(const std::string& path, int skin = 0);

  // Checks that the file's skin evaluates the same nodes as the stream's SKELETON.
  tl::expected<void, std::string> matches(const proto::SkeletonMessage& s) const;
  // Samples clip `clip` at clip-local `time` (already wrapped by the server);
  // `in_place`: with the root's horizontal translation and yaw removed, as
  // a root-moved frame carries it (PROTOCOL.md §6, anim::make_in_place).
  const anim::SkeletonPose& sample(int clip, float time, bool in_place = false);
  // The clip the server plays for index `clip` (< clip_count(), or the rest
  // pose for a file without clips), made additive against its first frame
  // when `additive`, as the server builds it (server/avatar_sim.cpp).
  const anim::Clip& clip(int clip, bool additive);
  // `mixer` (of this skeleton) evaluated, with models and palette; false if
  // the mixer refuses (a scratch or output too small cannot happen here).
  bool evaluate(anim::Mixer& mixer, const anim::SkeletonPose*& out, bool in_place = false);
  const anim::Skeleton& skeleton() const { return asset_.skins[skin_].skeleton; }
  const anim::SkinAsset& skin() const { return asset_.skins[skin_]; }
  const anim::GltfAsset& asset() const { return asset_; }
  std::size_t clip_count() const { return skin().clips.size(); }

 private:
  anim::GltfAsset asset_;
  int skin_ = 0;
  anim::Clip rest_;  // for files without animation
  anim::SkeletonPose pose_;
  std::vector<std::unique_ptr<const anim::Clip>> additive_;  // per clip, built on first use
  anim::MixerScratch scratch_;
  bool update_models();  // pose_.locals -> models -> palette
};

}  // namespace posecast::client
