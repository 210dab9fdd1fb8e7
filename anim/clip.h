#pragma once
// Clip: one animation evaluated against one Skeleton. Every node has a
// translation, a rotation and a scale track (a node without a channel gets a
// constant track holding its rest value), so sampling needs no lookup.
//
// Key data is structure-of-arrays in pools shared by all tracks of a kind.
// Build-time guarantees (clip_builder.cpp) that keep sampling branch-light:
//  * every track has at least two keys (a single key is stored twice), so
//    interval c always reads keys c and c + 1;
//  * inv_dt[k] = 1 / (t[k+1] - t[k]) (0 on a zero-length interval);
//  * LINEAR rotation keys are unit and sign-aligned to their predecessor, and
//    theta[k] (angle of interval k) and sinc_inv[k] = theta / sin(theta) are
//    precomputed, so slerp needs no trig at run time;
//  * CUBICSPLINE values hold three entries per key: in-tangent, value, out-tangent.
#include <cstdint>
#include <string>
#include <vector>

#include "anim/math.h"

namespace posecast::anim {

enum class Interpolation : uint8_t { kLinear = 0, kStep = 1, kCubicSpline = 2 };

const char* to_string(Interpolation i);

struct Track {
  uint32_t first_key = 0;    // into times / inv_dt (and theta / sinc_inv for rotations)
  uint32_t key_count = 0;    // >= 2
  uint32_t first_value = 0;  // into the value pool of the track's kind
  Interpolation interpolation = Interpolation::kLinear;
  bool animated = false;     // false: a constant track made from the rest pose
};

struct Clip {
  std::string name;
  float duration = 0;
  // Per evaluated node.
  std::vector<Track> translation_tracks, rotation_tracks, scale_tracks;
  // Key pools.
  std::vector<float> times, inv_dt;
  std::vector<float> theta, sinc_inv;  // indexed like times; used by rotation tracks
  std::vector<Vec3> vec_values;        // translation and scale values
  std::vector<Quat> quat_values;       // rotation values
  // Interpolation modes that occur in animated tracks (bit i = Interpolation i).
  uint8_t interpolation_mask = 0;

  std::size_t track_count() const { return translation_tracks.size() * 3; }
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
