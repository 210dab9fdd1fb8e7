#include "vmc/vmc_pose.h"

namespace posecast::vmc {

anim::Transform compose(const anim::Transform& a, const anim::Transform& b) {
  const anim::Vec3 scaled{a.scale.x * b.translation.x, a.scale.y * b.translation.y, a.scale.z * b.translation.z};
  anim::Transform out;
  out.translation = a.translation + anim::rotate(a.rotation, scaled);
  out.rotation = anim::normalize(anim::multiply(a.rotation, b.rotation));
  out.scale = {a.scale.x * b.scale.x, a.scale.y * b.scale.y, a.scale.z * b.scale.z};
  return out;
}

bool VmcPoseJob::Validate() const {
  bool valid = rig != nullptr && root != nullptr;
  if (!valid) return false;
  valid &= bones.size() == rig->bones.size();
  for (int32_t n : rig->root_chain) valid &= n >= 0 && std::size_t(n) < locals.size();
  for (const VmcBone& b : rig->bones)
    for (int32_t n : b.chain) valid &= n >= 0 && std::size_t(n) < locals.size();
  return valid;
}

bool VmcPoseJob::Run() const {
  if (!Validate()) return false;
  anim::Transform root_pose;
  for (int32_t n : rig->root_chain) root_pose = compose(root_pose, locals[n]);
  *root = {to_unity(root_pose.translation), to_unity(anim::canonical(root_pose.rotation))};
  for (std::size_t i = 0; i < bones.size(); ++i) {
    const VmcBone& b = rig->bones[i];
    // The common case (every joint mapped) is a chain of one: no composing.
    anim::Transform local = locals[b.chain.back()];
    if (b.chain.size() > 1) {
      local = locals[b.chain.front()];
      for (std::size_t k = 1; k < b.chain.size(); ++k) local = compose(local, locals[b.chain[k]]);
    }
    bones[i] = {to_unity(local.translation), to_unity(anim::canonical(local.rotation))};
  }
  return true;
}

}  // namespace posecast::vmc
