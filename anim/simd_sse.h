#pragma once
// SSE kernels (x86 SSE2). Only this header uses intrinsics.
#include <immintrin.h>

#include <cstddef>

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

// Transform as 10 packed floats (t.xyz, q.xyzw, s.xyz): the SoA kernels load
// it with unaligned vector loads at float offsets 0, 4 and 6.
static_assert(sizeof(Transform) == 40 && offsetof(Transform, rotation) == 12 && offsetof(Transform, scale) == 28);

// The twelve entries of T * R * S with one joint per lane (ozz SoaTransform
// -> SoaFloat4x4), m[row][col]; simd_avx2.h has the same with eight lanes.
struct SoaMatrix {
  __m128 m[3][4];
};
[[gnu::always_inline]] inline SoaMatrix soa_matrix(__m128 tx, __m128 ty, __m128 tz, __m128 qx, __m128 qy, __m128 qz,
                                                   __m128 qw, __m128 sx, __m128 sy, __m128 sz) {
  const __m128 one = _mm_set1_ps(1.0f);
  const __m128 x2 = qx + qx, y2 = qy + qy, z2 = qz + qz;
  const __m128 xx = qx * x2, yy = qy * y2, zz = qz * z2;
  const __m128 xy = qx * y2, xz = qx * z2, yz = qy * z2;
  const __m128 wx = qw * x2, wy = qw * y2, wz = qw * z2;
  return {{{(one - (yy + zz)) * sx, (xy - wz) * sy, (xz + wy) * sz, tx},
           {(xy + wz) * sx, (one - (xx + zz)) * sy, (yz - wx) * sz, ty},
           {(xz - wy) * sx, (yz + wx) * sy, (one - (xx + yy)) * sz, tz}}};
}

// The local matrices of four transforms: one transpose in (AoS -> SoA), the
// products with a joint per lane, one transpose out (SoA -> rows).
[[gnu::always_inline]] inline void local_matrices4(const Transform* t, Mat34* out) {
  const float* f = &t->translation.x;
  __m128 tx = _mm_loadu_ps(f), ty = _mm_loadu_ps(f + 10), tz = _mm_loadu_ps(f + 20), qx = _mm_loadu_ps(f + 30);
  _MM_TRANSPOSE4_PS(tx, ty, tz, qx);
  __m128 qy = _mm_loadu_ps(f + 4), qz = _mm_loadu_ps(f + 14), qw = _mm_loadu_ps(f + 24), sx = _mm_loadu_ps(f + 34);
  _MM_TRANSPOSE4_PS(qy, qz, qw, sx);
  // Offset 6, not 7: the last transform's sz is the span's last float.
  __m128 w_again = _mm_loadu_ps(f + 6), sx_again = _mm_loadu_ps(f + 16), sy = _mm_loadu_ps(f + 26),
         sz = _mm_loadu_ps(f + 36);
  _MM_TRANSPOSE4_PS(w_again, sx_again, sy, sz);
  SoaMatrix m = soa_matrix(tx, ty, tz, qx, qy, qz, qw, sx, sy, sz);
  for (int r = 0; r < 3; ++r) {
    _MM_TRANSPOSE4_PS(m.m[r][0], m.m[r][1], m.m[r][2], m.m[r][3]);
    for (int k = 0; k < 4; ++k) _mm_store_ps(out[k].m + 4 * r, m.m[r][k]);
  }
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
