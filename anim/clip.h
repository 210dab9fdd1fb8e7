#pragma once
// Clip: one animation evaluated against one Skeleton. Every node has a
// translation, a rotation and a scale track (a node without a channel gets a
// constant track holding its rest value), so sampling needs no lookup.
//
// Key times are stored once per distinct time array ("time track"): glTF
// exporters usually give many channels the same input accessor, so the
// interval search and the interpolation fraction are computed once per time
// track per sample, and each value track only interpolates. Build-time
// guarantees (clip_builder.cpp) that keep sampling branch-light:
//  * every time track has at least two keys (a single key is stored twice),
//    so interval c always reads keys c and c + 1;
//  * inv_dt[k] = 1 / (t[k+1] - t[k]) (0 on the last key and zero-length intervals);
//  * LINEAR rotation keys are unit and sign-aligned to their predecessor, and
//    theta (angle of the interval starting at the key) and
//    sinc_inv = theta / sin(theta) are precomputed, so slerp needs no trig;
//  * CUBICSPLINE tangents sit in pools of their own, since most tracks are linear.
#include <cstdint>
#include <string>
#include <vector>

#include "anim/math.h"

namespace posecast::anim {

enum class Interpolation : uint8_t { kLinear = 0, kStep = 1, kCubicSpline = 2 };

const char* to_string(Interpolation i);

struct TimeTrack {
  uint32_t first_key = 0;  // into times / inv_dt
  uint32_t key_count = 0;  // >= 2
};

struct alignas(16) QuatKey {
  float theta = 0, sinc_inv = 1, pad_[2] = {};
  Quat value;
};

struct VecTangents {
  Vec3 in, out;
};

struct QuatTangents {
  Quat in, out;
};

struct Track {
  uint32_t time_track = 0;     // into Clip::time_tracks
  uint32_t first_value = 0;    // into vec_values or quat_keys (key_count entries)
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
  std::vector<TimeTrack> time_tracks;
  std::vector<float> times, inv_dt;
  std::vector<Vec3> vec_values;    // translation and scale keys
  std::vector<QuatKey> quat_keys;  // rotation keys
  std::vector<VecTangents> vec_tangents;
  std::vector<QuatTangents> quat_tangents;
  // Interpolation modes that occur in animated tracks (bit i = Interpolation
  // i); constant tracks are LINEAR. build_clip sets it; a Clip put together
  // otherwise keeps all three modes, so sampling reads each track's mode
  // (only a clip whose mask is LINEAR alone is sampled without).
  uint8_t interpolation_mask = 0b111;

  std::size_t node_count() const { return tracks.size(); }
  uint32_t key_count(const Track& t) const { return time_tracks[t.time_track].key_count; }
  const float* key_times(const Track& t) const { return times.data() + time_tracks[t.time_track].first_key; }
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

// A clip of constant tracks holding the rest pose: what a file without
// animation plays.
Clip build_rest_clip(const std::vector<Transform>& rest_pose);

}  // namespace posecast::anim
