#pragma once
// Scalar reference kernels: the behaviour the SSE path must reproduce.
#include "anim/clip.h"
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

// out = parent * matrix_from_transform(local).
[[gnu::always_inline]] inline void multiply(const Mat34& parent, const Transform& local, Mat34& out) {
  const Mat34 m = matrix_from_transform(local);
  multiply(parent, m, out);
}

// Slerp between two LINEAR rotation keys (see the SSE version).
[[gnu::always_inline]] inline Quat slerp_keys(const QuatKey& k0, const QuatKey& k1, float u) {
  auto sinc = [](float x) {
    const float s = x * x;
    return 1.0f + s * (-1.0f / 6 + s * (1.0f / 120 + s * (-1.0f / 5040 + s * (1.0f / 362880))));
  };
  const float wa = (1 - u) * sinc((1 - u) * k0.theta) * k0.sinc_inv;
  const float wb = u * sinc(u * k0.theta) * k0.sinc_inv;
  const Quat a = k0.value, b = k1.value;
  return {a.x * wa + b.x * wb, a.y * wa + b.y * wb, a.z * wa + b.z * wb, a.w * wa + b.w * wb};
}

}  // namespace posecast::anim::simd::ref
