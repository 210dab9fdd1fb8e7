#pragma once
// Bounds of every local translation a clip can produce (keys, rest values,
// and for CUBICSPLINE the convex hull of each segment's Bezier control points,
// which contains the whole curve, overshoot included).
#include "anim/clip.h"

namespace posecast::anim {

struct Box3 {
  Vec3 min{1e30f, 1e30f, 1e30f}, max{-1e30f, -1e30f, -1e30f};
  void add(Vec3 p);
  bool empty() const { return min.x > max.x; }
};

Box3 translation_bounds(const Clip& clip);

}  // namespace posecast::anim
