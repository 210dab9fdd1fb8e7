#pragma once
// Root motion: the horizontal travel of an avatar taken out of its clips.
//
// The root is the skeleton's top joint (root_motion_node: the first joint in
// parents-first order, the demo's `hips`); its motion is read in its parent's
// space, which is the avatar's space when the nodes above it stay at rest
// (the demo's helper `Avatar` is the identity). Y is up. The root's
// reference frame at clip time t is the planar transform
//   M(t) = T(p.x, 0, p.z) * Ry(yaw(q))
// of its local translation p and rotation q, with yaw(q) the twist of q
// about +Y (q = twist * swing, twist = normalize(0, q.y, 0, q.w), so yaw =
// 2 atan2(q.y, q.w), wrapped to (-pi, pi]). Then
//  * "in place": the root's local becomes M(t)^-1 * local =
//    (translation (0, p.y, 0), rotation conj(twist) * q, scale kept), the
//    pose with its horizontal travel and heading removed (make_in_place);
//  * the motion from clip time t0 to t1 is the planar transform
//    M(t0)^-1 * M(t1), expressed in the frame of M(t0), so integrating it as
//    world = world * delta places the in-place pose exactly where the clip
//    would have drawn it (RootMotionJob).
// Across a loop wrap the clip is unrolled: at unwrapped time T = n D + r
// (D the duration, r in [0, D)) the frame is L^n * M(0)^-1 * M(r), with
// L = M(0)^-1 * M(D) the motion of one whole loop, so the delta over
// [T0, T1] is the motion over [r0, D], then n1 - n0 - 1 whole loops, then
// [0, r1], and a walk never snaps back. A clamped clip has no loops: T is
// clamped to [0, D]. Everything here is in double and allocation-free.
#include <cstdint>
#include <optional>
#include <string_view>

#include "anim/clip.h"
#include "anim/playback.h"
#include "anim/skeleton.h"

namespace posecast::anim {

// Per avatar: off (the clip as it is, today's default), in place (the root's
// horizontal translation and yaw removed from the pose; the avatar stays
// where it is) or apply (removed and integrated into a world transform).
enum class RootMotionMode : uint8_t { kOff, kInPlace, kApply };
const char* to_string(RootMotionMode m);  // "off", "in_place", "apply"
std::optional<RootMotionMode> parse_root_motion_mode(std::string_view s);

// A rigid transform of the ground plane: x and z (Y up) and a yaw about +Y
// in radians, applied as T(x, 0, z) * Ry(yaw); Ry(a) turns +Z towards +X
// for a > 0 (the quaternion (0, sin a/2, 0, cos a/2)).
struct PlanarMotion {
  double x = 0, z = 0, yaw = 0;
};

// a then b in a's frame: T(a) * T(b).
PlanarMotion compose(const PlanarMotion& a, const PlanarMotion& b);
PlanarMotion inverse(const PlanarMotion& a);
// a composed with itself k times (k < 0: the inverse's), in O(log |k|) steps.
PlanarMotion power(const PlanarMotion& a, int64_t k);
// An angle wrapped to (-pi, pi].
double wrap_angle(double radians);

// The twist of q about +Y, in (-pi, pi]; 0 when q has no such component
// (a half turn about a horizontal axis, where the heading is undefined).
double yaw_of(const Quat& q);
// M(t) of a root local transform, and the transform with M(t) removed.
PlanarMotion planar_frame(const Transform& root);
Transform make_in_place(const Transform& root);

// The skeleton's top joint (the first joint node, parents first), or -1 for
// a skeleton without joints.
int root_motion_node(const Skeleton& s);

// The root motion of one clip between two unwrapped clip times (as the
// Mixer's clocks and PlaybackClock keep them): M(T0)^-1 * M(T1) with the
// loop unrolled as above. from > to (a negative rate) gives the inverse of
// the forward motion. A clip of duration 0 does not move.
struct RootMotionJob {
  const Clip* clip = nullptr;
  int root = -1;                  // node index, < clip->node_count()
  double from = 0, to = 0;        // unwrapped seconds, finite
  WrapMode wrap = WrapMode::kLoop;
  PlanarMotion* output = nullptr;

  bool Validate() const;
  bool Run() const;
};

}  // namespace posecast::anim
