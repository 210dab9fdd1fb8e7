#pragma once
// SkeletonPose: the per-avatar buffers of one skeleton (locals, models,
// palette, sampling cursors), all sized when the avatar is created so the
// tick never allocates. update_pose runs the three jobs in order.
#include <vector>

#include "anim/clip.h"
#include "anim/sampling.h"
#include "anim/skeleton.h"

namespace posecast::anim {

struct SkeletonPose {
  std::vector<Transform> locals;  // per node
  std::vector<Mat34> models;      // per node
  std::vector<Mat34> palette;     // per joint
  SamplingContext context;

  SkeletonPose() = default;
  explicit SkeletonPose(const Skeleton& s)
      : locals(s.node_count()), models(s.node_count()), palette(s.joint_count()),
        context(s.node_count()) {}
};

// Sample `clip` at clip-local `time`, then model space, then the palette.
bool update_pose(const Skeleton& skeleton, const Clip& clip, float time, SkeletonPose& pose);

}  // namespace posecast::anim
