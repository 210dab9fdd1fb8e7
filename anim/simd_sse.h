#pragma once
// SSE kernels (x86 SSE2). Only this header uses intrinsics.
#include <immintrin.h>

#include "anim/clip.h"
#include "anim/math.h"

namespace posecast::anim::simd::sse {

struct Rows {
  __m128 r0, r1, r2;
};

[[gnu::always_inline]] inline Rows load_rows(const Mat34& m) {
  return {_mm_load_ps(m.m), _mm_load_ps(m.m + 4), _mm_load_ps(m.m + 8)};
}

// out.row_i = a_i0 * b.row0 + a_i1 * b.row1 + a_i2 * b.row2 + (0, 0, 0, a_i3).
[[gnu::always_inline]] inline void multiply_rows(const Mat34& a, const Rows& b, Mat34& out) {
  const __m128 w_mask = _mm_castsi128_ps(_mm_set_epi32(-1, 0, 0, 0));
  for (int i = 0; i < 3; ++i) {
    const __m128 ai = _mm_load_ps(a.m + 4 * i);
    __m128 r = _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(0, 0, 0, 0)), b.r0);
    r = _mm_add_ps(r, _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(1, 1, 1, 1)), b.r1));
    r = _mm_add_ps(r, _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(2, 2, 2, 2)), b.r2));
    _mm_store_ps(out.m + 4 * i, _mm_add_ps(r, _mm_and_ps(ai, w_mask)));
  }
}

// The rows of T * R * S built in registers: going through a Mat34 in memory
// would store scalars and reload vectors, which stalls store forwarding.
[[gnu::always_inline]] inline Rows rows_from_transform(const Transform& t) {
  const Quat q = t.rotation;
  const float x2 = q.x + q.x, y2 = q.y + q.y, z2 = q.z + q.z;
  const float xx = q.x * x2, yy = q.y * y2, zz = q.z * z2;
  const float xy = q.x * y2, xz = q.x * z2, yz = q.y * z2;
  const float wx = q.w * x2, wy = q.w * y2, wz = q.w * z2;
  const __m128 s = _mm_set_ps(1.0f, t.scale.z, t.scale.y, t.scale.x);
  return {_mm_mul_ps(_mm_set_ps(t.translation.x, xz + wy, xy - wz, 1 - (yy + zz)), s),
          _mm_mul_ps(_mm_set_ps(t.translation.y, yz - wx, 1 - (xx + zz), xy + wz), s),
          _mm_mul_ps(_mm_set_ps(t.translation.z, 1 - (xx + yy), yz + wx, xz - wy), s)};
}

// out = parent * matrix_from_transform(local).
[[gnu::always_inline]] inline void multiply(const Mat34& parent, const Transform& local, Mat34& out) {
  multiply_rows(parent, rows_from_transform(local), out);
}

// out = a * b: per row three broadcasts, three multiplies, three adds, one mask.
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  multiply_rows(a, load_rows(b), out);
}

// Slerp between two LINEAR rotation keys with the interval's precomputed
// theta and theta / sin(theta) (clip.h): weights u sinc(u theta) / sinc(theta)
// and (1 - u) sinc((1 - u) theta) / sinc(theta), both sincs in one register
// (Taylor to x^8 on [0, pi/2]: relative error < 2.3e-6).
[[gnu::always_inline]] inline Quat slerp_keys(const QuatKey& k0, const QuatKey& k1, float u) {
  const __m128 uu = _mm_set_ps(0.0f, 0.0f, u, 1.0f - u);
  const __m128 x = _mm_mul_ps(uu, _mm_set1_ps(k0.theta));
  const __m128 s = _mm_mul_ps(x, x);
  __m128 p = _mm_set1_ps(1.0f / 362880);
  p = _mm_add_ps(_mm_mul_ps(p, s), _mm_set1_ps(-1.0f / 5040));
  p = _mm_add_ps(_mm_mul_ps(p, s), _mm_set1_ps(1.0f / 120));
  p = _mm_add_ps(_mm_mul_ps(p, s), _mm_set1_ps(-1.0f / 6));
  p = _mm_add_ps(_mm_mul_ps(p, s), _mm_set1_ps(1.0f));
  const __m128 w = _mm_mul_ps(_mm_mul_ps(p, uu), _mm_set1_ps(k0.sinc_inv));
  const __m128 a = _mm_load_ps(&k0.value.x), b = _mm_load_ps(&k1.value.x);
  const __m128 q = _mm_add_ps(_mm_mul_ps(_mm_shuffle_ps(w, w, _MM_SHUFFLE(0, 0, 0, 0)), a),
                              _mm_mul_ps(_mm_shuffle_ps(w, w, _MM_SHUFFLE(1, 1, 1, 1)), b));
  Quat out;
  _mm_storeu_ps(&out.x, q);
  return out;
}

}  // namespace posecast::anim::simd::sse
