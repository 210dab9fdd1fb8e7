#pragma once
// The pose a VMC peer sees, and the one coordinate change between glTF and
// VMC's Unity space.
//
// glTF is right-handed, Unity left-handed, both Y up, metres, humanoids
// facing +z. Mirroring the x axis, M = diag(-1, 1, 1), maps one onto the
// other: a point p becomes M p, so (x, y, z) -> (-x, y, z); a rotation R
// becomes M R M. For R = q v q^-1 with q = (u, w), M R M rotates about the
// mirrored axis by the opposite angle (a mirror reverses handedness), whose
// quaternion is (M u * -1, w) = (x, -y, -z, w). Worked example (tested):
// 90 degrees about +y in glTF, q = (0, sin 45, 0, cos 45), takes (1, 0, 0)
// to (0, 0, -1). In Unity the point is (-1, 0, 0), the result (0, 0, -1)
// and the quaternion (0, -sin 45, 0, cos 45): the same formula v' = q v q^-1
// with it takes (-1, 0, 0) to (0, 0, -1). The change is its own inverse.
#include <span>

#include "anim/math.h"
#include "vmc/bone_map.h"

namespace posecast::vmc {

inline anim::Vec3 to_unity(anim::Vec3 p) { return {-p.x, p.y, p.z}; }
inline anim::Quat to_unity(anim::Quat q) { return {q.x, -q.y, -q.z, q.w}; }
inline anim::Vec3 from_unity(anim::Vec3 p) { return to_unity(p); }
inline anim::Quat from_unity(anim::Quat q) { return to_unity(q); }

// A bone's (or the root's) local position and rotation, in Unity space.
struct VmcBonePose {
  anim::Vec3 position{};
  anim::Quat rotation{};
};

// parent * child for TRS (scale carried along component-wise: exact for
// uniform scale, the usual approximation otherwise; VMC has no scale).
anim::Transform compose(const anim::Transform& parent, const anim::Transform& child);

// Converts node locals (Skeleton order) into the root pose and one pose per
// rig bone (rig.bones order). Runtime: no allocation.
struct VmcPoseJob {
  const VmcRig* rig = nullptr;
  std::span<const anim::Transform> locals;  // per evaluated node
  VmcBonePose* root = nullptr;
  std::span<VmcBonePose> bones;              // rig->bones.size()

  bool Validate() const;
  bool Run() const;
};

}  // namespace posecast::vmc
