#pragma once
// The world transform block of a root-moved frame (PROTOCOL.md §6), written
// and read the same way in a POSE message and in every UDP pose datagram
// (§12): f32 x, y, z, yaw. A read checks every value: short is truncated,
// NaN or infinity non_finite, |yaw| > pi out_of_range.
#include <cmath>

#include "proto/byte_io.h"
#include "proto/pose_frame.h"

namespace posecast::proto {

inline void write_world_block(ByteWriter& w, const WorldTransform& t) {
  w.f32(t.translation.x);
  w.f32(t.translation.y);
  w.f32(t.translation.z);
  w.f32(t.yaw);
}

inline Result<WorldTransform> read_world_block(ByteReader& r) {
  WorldTransform t;
  if (!r.f32(t.translation.x) || !r.f32(t.translation.y) || !r.f32(t.translation.z) || !r.f32(t.yaw))
    return Fail(ProtoError::kTruncated);
  for (float v : {t.translation.x, t.translation.y, t.translation.z, t.yaw})
    if (!std::isfinite(v)) return Fail(ProtoError::kNonFinite);
  if (std::fabs(t.yaw) > kMaxWorldYaw) return Fail(ProtoError::kOutOfRange);
  return t;
}

}  // namespace posecast::proto
