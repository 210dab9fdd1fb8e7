#pragma once
// LocalToModelJob: local TRS -> model-space matrices in one forward pass,
// models[i] = models[parents[i]] * matrix(locals[i]), roots use `root`
// (identity by default). Requires parents[i] < i (Skeleton guarantees it);
// Run() returns false at the first parent that does not precede its child.
#include <cstdint>
#include <span>

#include "anim/math.h"

namespace posecast::anim {

struct LocalToModelJob {
  std::span<const int16_t> parents;
  std::span<const Transform> locals;  // >= parents.size()
  std::span<Mat34> models;            // >= parents.size()
  const Mat34* root = nullptr;        // null: identity

  bool Validate() const;
  bool Run() const;
};

}  // namespace posecast::anim
