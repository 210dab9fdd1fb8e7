#pragma once
// PaletteJob: skinning matrices, palette[j] = models[joint_nodes[j]] * inverse_binds[j]
// (the glTF joint matrix; the skinned mesh node's own transform is not applied).
// Run() uses the kernels of simd_path() (SSE2 or AVX2+FMA), RunReference()
// the scalar one; all are tested.
// Both return false at the first joint index outside `models`.
#include <cstdint>
#include <span>

#include "anim/math.h"

namespace posecast::anim {

struct PaletteJob {
  std::span<const Mat34> models;         // per skeleton node
  std::span<const int32_t> joint_nodes;  // per joint: index into models
  std::span<const Mat34> inverse_binds;  // per joint
  std::span<Mat34> palette;              // >= joint count

  bool Validate() const;
  bool Run() const;
  bool RunReference() const;
};

}  // namespace posecast::anim
