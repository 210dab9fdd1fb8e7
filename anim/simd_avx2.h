#pragma once
// AVX2 + FMA kernels: eight joints per __m256, one joint per 128-bit lane
// pair (joints k and k + 4 share a transpose, so no shuffle crosses lanes).
// Every function carries the target attribute instead of the build using
// -mavx2, so nothing here can leak AVX2 code into the baseline build (no
// inline function is emitted twice with different targets). Callers must be
// attributed too and must run only when simd_path() == SimdPath::kAvx2.
#include <immintrin.h>

#include "anim/math.h"
#include "anim/simd_sse.h"

#define POSECAST_AVX2 __attribute__((target("avx2,fma")))
#define POSECAST_AVX2_INLINE __attribute__((target("avx2,fma"), always_inline)) inline

namespace posecast::anim::simd::avx2 {

// Four floats at lo into the low lane, four at hi into the high lane.
POSECAST_AVX2_INLINE __m256 load_lanes(const float* lo, const float* hi) {
  return _mm256_insertf128_ps(_mm256_castps128_ps256(_mm_loadu_ps(lo)), _mm_loadu_ps(hi), 1);
}

// The 4 x 4 transpose of each 128-bit lane.
POSECAST_AVX2_INLINE void transpose_lanes(__m256& a, __m256& b, __m256& c, __m256& d) {
  const __m256 t0 = _mm256_unpacklo_ps(a, b), t1 = _mm256_unpacklo_ps(c, d);
  const __m256 t2 = _mm256_unpackhi_ps(a, b), t3 = _mm256_unpackhi_ps(c, d);
  a = _mm256_shuffle_ps(t0, t1, _MM_SHUFFLE(1, 0, 1, 0));
  b = _mm256_shuffle_ps(t0, t1, _MM_SHUFFLE(3, 2, 3, 2));
  c = _mm256_shuffle_ps(t2, t3, _MM_SHUFFLE(1, 0, 1, 0));
  d = _mm256_shuffle_ps(t2, t3, _MM_SHUFFLE(3, 2, 3, 2));
}

struct SoaMatrix {
  __m256 m[3][4];  // m[row][col], one joint per lane (see sse::SoaMatrix)
};
POSECAST_AVX2_INLINE SoaMatrix soa_matrix(__m256 tx, __m256 ty, __m256 tz, __m256 qx, __m256 qy, __m256 qz, __m256 qw,
                                          __m256 sx, __m256 sy, __m256 sz) {
  const __m256 one = _mm256_set1_ps(1.0f);
  const __m256 x2 = qx + qx, y2 = qy + qy, z2 = qz + qz;
  const __m256 xx = qx * x2, yy = qy * y2, zz = qz * z2;
  const __m256 xy = qx * y2, xz = qx * z2, yz = qy * z2;
  return {{{(one - (yy + zz)) * sx, _mm256_fnmadd_ps(qw, z2, xy) * sy, _mm256_fmadd_ps(qw, y2, xz) * sz, tx},
           {_mm256_fmadd_ps(qw, z2, xy) * sx, (one - (xx + zz)) * sy, _mm256_fnmadd_ps(qw, x2, yz) * sz, ty},
           {_mm256_fnmadd_ps(qw, y2, xz) * sx, _mm256_fmadd_ps(qw, x2, yz) * sy, (one - (xx + yy)) * sz, tz}}};
}

// The local matrices T * R * S of eight transforms (see sse::local_matrices4).
POSECAST_AVX2_INLINE void local_matrices8(const Transform* t, Mat34* out) {
  const float* f = &t->translation.x;
  auto lanes = [f](int k, int offset) POSECAST_AVX2 { return load_lanes(f + 10 * k + offset, f + 10 * (k + 4) + offset); };
  __m256 tx = lanes(0, 0), ty = lanes(1, 0), tz = lanes(2, 0), qx = lanes(3, 0);
  transpose_lanes(tx, ty, tz, qx);
  __m256 qy = lanes(0, 4), qz = lanes(1, 4), qw = lanes(2, 4), sx = lanes(3, 4);
  transpose_lanes(qy, qz, qw, sx);
  __m256 w_again = lanes(0, 6), sx_again = lanes(1, 6), sy = lanes(2, 6), sz = lanes(3, 6);
  transpose_lanes(w_again, sx_again, sy, sz);
  SoaMatrix m = soa_matrix(tx, ty, tz, qx, qy, qz, qw, sx, sy, sz);
  for (int r = 0; r < 3; ++r) {
    transpose_lanes(m.m[r][0], m.m[r][1], m.m[r][2], m.m[r][3]);
    for (int k = 0; k < 4; ++k) {
      _mm_store_ps(out[k].m + 4 * r, _mm256_castps256_ps128(m.m[r][k]));
      _mm_store_ps(out[k + 4].m + 4 * r, _mm256_extractf128_ps(m.m[r][k], 1));
    }
  }
}

// out = parent * local (also the palette's model * inverse bind): each row
// two short FMA chains added, so a child waits 12 cycles for its parent
// rather than 16. In-register permutes measured faster than broadcasting the
// parent's entries from memory (5.7 against 6.2 ns/joint local-to-model).
// out may alias local.
POSECAST_AVX2_INLINE void multiply(const Mat34& parent, const Mat34& local, Mat34& out) {
  const __m128 l0 = _mm_load_ps(local.m), l1 = _mm_load_ps(local.m + 4), l2 = _mm_load_ps(local.m + 8);
  const __m128 w_mask = _mm_castsi128_ps(_mm_set_epi32(-1, 0, 0, 0));
  __m128 rows[3];
  for (int i = 0; i < 3; ++i) {
    const __m128 a = _mm_load_ps(parent.m + 4 * i);
    const __m128 r = _mm_fmadd_ps(_mm_permute_ps(a, _MM_SHUFFLE(0, 0, 0, 0)), l0, _mm_and_ps(a, w_mask));
    const __m128 s = _mm_fmadd_ps(_mm_permute_ps(a, _MM_SHUFFLE(2, 2, 2, 2)), l2,
                                  _mm_mul_ps(_mm_permute_ps(a, _MM_SHUFFLE(1, 1, 1, 1)), l1));
    rows[i] = _mm_add_ps(r, s);
  }
  for (int i = 0; i < 3; ++i) _mm_store_ps(out.m + 4 * i, rows[i]);
}

}  // namespace posecast::anim::simd::avx2
