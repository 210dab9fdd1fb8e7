#pragma once
// SSE kernels (x86 SSE2). Only this header uses intrinsics.
#include <immintrin.h>

#include "anim/math.h"

namespace posecast::anim::simd::sse {

// out.row_i = a_i0 * b.row0 + a_i1 * b.row1 + a_i2 * b.row2 + (0, 0, 0, a_i3):
// three broadcasts, three multiplies, three adds and one mask per row.
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  const __m128 b0 = _mm_load_ps(b.m), b1 = _mm_load_ps(b.m + 4), b2 = _mm_load_ps(b.m + 8);
  const __m128 w_mask = _mm_castsi128_ps(_mm_set_epi32(-1, 0, 0, 0));
  for (int i = 0; i < 3; ++i) {
    const __m128 ai = _mm_load_ps(a.m + 4 * i);
    __m128 r = _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(0, 0, 0, 0)), b0);
    r = _mm_add_ps(r, _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(1, 1, 1, 1)), b1));
    r = _mm_add_ps(r, _mm_mul_ps(_mm_shuffle_ps(ai, ai, _MM_SHUFFLE(2, 2, 2, 2)), b2));
    _mm_store_ps(out.m + 4 * i, _mm_add_ps(r, _mm_and_ps(ai, w_mask)));
  }
}

}  // namespace posecast::anim::simd::sse
