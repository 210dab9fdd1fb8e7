#pragma once
// Clip: one animation evaluated against one Skeleton. Every node has a
// translation, a rotation and a scale track (a node without a channel gets a
// constant track holding its rest value), so sampling needs no lookup.
//
// Key data lives in pools shared by all tracks of a kind, one struct per key
// holding everything one interval reads (time, 1/dt, slerp constants, value),
// so sampling an interval touches one or two adjacent cache lines. Cubic
// tangents sit in a pool of their own, since most tracks are linear.
// Build-time guarantees (clip_builder.cpp) that keep sampling branch-light:
//  * every track has at least two keys (a single key is stored twice), so
//    interval c always reads keys c and c + 1;
//  * inv_dt = 1 / (t[k+1] - t[k]) for LINEAR (0 for STEP, the last key, and a
//    zero-length interval);
//  * LINEAR rotation keys are unit and sign-aligned to their predecessor, and
//    theta (angle of the interval starting at the key) and
//    sinc_inv = theta / sin(theta) are precomputed, so slerp needs no trig.
#include <cstdint>
#include <string>
#include <vector>

#include "anim/math.h"

namespace posecast::anim {

enum class Interpolation : uint8_t { kLinear = 0, kStep = 1, kCubicSpline = 2 };

const char* to_string(Interpolation i);

struct VecKey {
  float time, inv_dt;
  Vec3 value;
};

struct alignas(16) QuatKey {
  float time, inv_dt, theta, sinc_inv;
  Quat value;
};

struct VecTangents {
  Vec3 in, out;
};

struct QuatTangents {
  Quat in, out;
};

struct Track {
  uint32_t first_key = 0;      // into vec_keys or quat_keys
  uint32_t key_count = 0;      // >= 2
  uint32_t first_tangent = 0;  // CUBICSPLINE only: into vec_tangents or quat_tangents
  Interpolation interpolation = Interpolation::kLinear;
  bool animated = false;       // false: a constant track made from the rest pose
};

// The three tracks of one node, adjacent so a node's sampling reads one line.
struct NodeTracks {
  Track translation, rotation, scale;
};

struct Clip {
  std::string name;
  float duration = 0;
  std::vector<NodeTracks> tracks;  // per evaluated node
  std::vector<VecKey> vec_keys;    // translation and scale keys
  std::vector<QuatKey> quat_keys;  // rotation keys
  std::vector<VecTangents> vec_tangents;
  std::vector<QuatTangents> quat_tangents;
  // Interpolation modes that occur in animated tracks (bit i = Interpolation i).
  uint8_t interpolation_mask = 0;

  std::size_t node_count() const { return tracks.size(); }
};

// One animation channel's samples before they are packed into a Clip.
struct RawTrack {
  Interpolation interpolation = Interpolation::kLinear;
  std::vector<float> times;
  // Vec3 or Quat values as floats: count * (3|4) * (CUBICSPLINE ? 3 : 1).
  std::vector<float> values;
};

struct RawNodeChannels {
  RawTrack translation, rotation, scale;  // empty times = not animated
};

// Packs raw channels (one entry per skeleton node) into a Clip. Rest values
// fill the tracks that have no channel. Duration = the largest key time.
// Inputs must already be validated (increasing times, finite values, counts).
Clip build_clip(std::string name, const std::vector<Transform>& rest_pose,
                const std::vector<RawNodeChannels>& channels);

}  // namespace posecast::anim
