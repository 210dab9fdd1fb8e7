#pragma once
// Scalar reference kernels: the behaviour the SSE path must reproduce.
#include "anim/math.h"

namespace posecast::anim::simd::ref {

// out = a * b (affine; out may not alias a or b).
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  for (int i = 0; i < 3; ++i) {
    const float a0 = a.m[i * 4 + 0], a1 = a.m[i * 4 + 1], a2 = a.m[i * 4 + 2], a3 = a.m[i * 4 + 3];
    for (int j = 0; j < 4; ++j) {
      out.m[i * 4 + j] = a0 * b.m[j] + a1 * b.m[4 + j] + a2 * b.m[8 + j] + (j == 3 ? a3 : 0.0f);
    }
  }
}

}  // namespace posecast::anim::simd::ref
