#include "anim/pose.h"

#include "anim/local_to_model.h"
#include "anim/palette.h"

namespace posecast::anim {

bool update_pose(const Skeleton& skeleton, const Clip& clip, float time, SkeletonPose& pose) {
  const SamplingJob sampling{.clip = &clip, .time = time, .context = &pose.context, .output = pose.locals};
  const LocalToModelJob l2m{.parents = skeleton.parents, .locals = pose.locals, .models = pose.models};
  const PaletteJob palette{.models = pose.models, .joint_nodes = skeleton.joint_nodes,
                           .inverse_binds = skeleton.inverse_binds, .palette = pose.palette};
  return sampling.Run() && l2m.Run() && palette.Run();
}

}  // namespace posecast::anim
