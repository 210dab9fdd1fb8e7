#pragma once
// AVX2 + FMA kernels (and F16C, which every AVX2 CPU has, for binary16):
// eight joints per __m256, one joint per 128-bit lane
// pair (joints k and k + 4 share a transpose, so no shuffle crosses lanes).
// Every function carries the target attribute instead of the build using
// -mavx2, so nothing here can leak AVX2 code into the baseline build (no
// inline function is emitted twice with different targets). Callers must be
// attributed too and must run only when simd_path() == SimdPath::kAvx2.
#include <immintrin.h>

#include "anim/math.h"
#include "anim/simd_sse.h"

#define POSECAST_AVX2 __attribute__((target("avx2,fma,f16c")))
#define POSECAST_AVX2_INLINE __attribute__((target("avx2,fma,f16c"), always_inline)) inline
// For code that must round as the scalar code does (the TRS_Q codec: bit for
// bit): g++ contracts a * b + c into one FMA wherever FMA is enabled, even in
// ISO mode, and an FMA rounds once where the scalar code rounds twice.
#define POSECAST_AVX2_EXACT __attribute__((target("avx2,fma,f16c"), optimize("fp-contract=off")))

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

// Eight Vec3 (24 floats from p, none past them) as x, y and z of lanes 0-7:
// three loads, each lane blended from the load that holds it, then put in
// order.
POSECAST_AVX2_INLINE void deinterleave3(const float* p, __m256& x, __m256& y, __m256& z) {
  const __m256 a = _mm256_loadu_ps(p), b = _mm256_loadu_ps(p + 8), c = _mm256_loadu_ps(p + 16);
  // a: x0 y0 z0 x1 y1 z1 x2 y2   b: z2 x3 y3 z3 x4 y4 z4 x5   c: y5 z5 x6 y6 z6 x7 y7 z7
  const __m256 tx = _mm256_blend_ps(_mm256_blend_ps(a, b, 0b10010010), c, 0b00100100);  // x0 x3 x6 x1 x4 x7 x2 x5
  const __m256 ty = _mm256_blend_ps(_mm256_blend_ps(a, b, 0b00100100), c, 0b01001001);  // y5 y0 y3 y6 y1 y4 y7 y2
  const __m256 tz = _mm256_blend_ps(_mm256_blend_ps(a, b, 0b01001001), c, 0b10010010);  // z2 z5 z0 z3 z6 z1 z4 z7
  x = _mm256_permutevar8x32_ps(tx, _mm256_setr_epi32(0, 3, 6, 1, 4, 7, 2, 5));
  y = _mm256_permutevar8x32_ps(ty, _mm256_setr_epi32(1, 4, 7, 2, 5, 0, 3, 6));
  z = _mm256_permutevar8x32_ps(tz, _mm256_setr_epi32(2, 5, 0, 3, 6, 1, 4, 7));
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

// The local matrices T * R * S of eight transforms (see sse::local_matrices4),
// left in the lane pairs multiply2 takes: rows[r][k] is row r of joint k in
// the low lane and of joint k + 4 in the high lane.
struct LocalRows8 {
  __m256 rows[3][4];
};
POSECAST_AVX2_INLINE LocalRows8 local_rows8(const Transform* t) {
  const float* f = &t->translation.x;
  auto lanes = [f](int k, int offset) POSECAST_AVX2 { return load_lanes(f + 10 * k + offset, f + 10 * (k + 4) + offset); };
  __m256 tx = lanes(0, 0), ty = lanes(1, 0), tz = lanes(2, 0), qx = lanes(3, 0);
  transpose_lanes(tx, ty, tz, qx);
  __m256 qy = lanes(0, 4), qz = lanes(1, 4), qw = lanes(2, 4), sx = lanes(3, 4);
  transpose_lanes(qy, qz, qw, sx);
  __m256 w_again = lanes(0, 6), sx_again = lanes(1, 6), sy = lanes(2, 6), sz = lanes(3, 6);
  transpose_lanes(w_again, sx_again, sy, sz);
  SoaMatrix m = soa_matrix(tx, ty, tz, qx, qy, qz, qw, sx, sy, sz);
  LocalRows8 out;
  for (int r = 0; r < 3; ++r) {
    transpose_lanes(m.m[r][0], m.m[r][1], m.m[r][2], m.m[r][3]);
    for (int k = 0; k < 4; ++k) out.rows[r][k] = m.m[r][k];
  }
  return out;
}

POSECAST_AVX2_INLINE void store_lanes(__m256 v, float* lo, float* hi) {
  _mm_store_ps(lo, _mm256_castps256_ps128(v));
  _mm_store_ps(hi, _mm256_extractf128_ps(v, 1));
}

POSECAST_AVX2_INLINE void local_matrices8(const Transform* t, Mat34* out) {
  const LocalRows8 l = local_rows8(t);
  for (int r = 0; r < 3; ++r)
    for (int k = 0; k < 4; ++k) store_lanes(l.rows[r][k], out[k].m + 4 * r, out[k + 4].m + 4 * r);
}

// out = parent * local (also the palette's model * inverse bind): each row
// two short FMA chains added, so a child waits 12 cycles for its parent
// rather than 16. In-register permutes measured faster than broadcasting the
// parent's entries from memory (5.7 against 6.2 ns/joint local-to-model).
// multiply_rows takes local's rows in registers. out may alias local.
POSECAST_AVX2_INLINE void multiply_rows(const Mat34& parent, __m128 l0, __m128 l1, __m128 l2, Mat34& out) {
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
POSECAST_AVX2_INLINE void multiply(const Mat34& parent, const Mat34& local, Mat34& out) {
  multiply_rows(parent, _mm_load_ps(local.m), _mm_load_ps(local.m + 4), _mm_load_ps(local.m + 8), out);
}

// Two independent products in one pass, one per 128-bit lane:
// out_lo = a_lo * b_lo and out_hi = a_hi * b_hi, b's rows lane-paired
// (b[r]: row r of b_lo low, of b_hi high). Each lane runs multiply()'s
// operations in multiply()'s order, so both equal multiply()'s bit for bit,
// for half the instructions. Every load comes before the stores, so an
// output may alias an input.
POSECAST_AVX2_INLINE void multiply2(const Mat34& a_lo, const Mat34& a_hi, const __m256 b[3], Mat34& out_lo,
                                    Mat34& out_hi) {
  const __m256 w_mask = _mm256_castsi256_ps(_mm256_set_epi32(-1, 0, 0, 0, -1, 0, 0, 0));
  __m256 rows[3];
  for (int i = 0; i < 3; ++i) {
    const __m256 a = load_lanes(a_lo.m + 4 * i, a_hi.m + 4 * i);
    const __m256 r = _mm256_fmadd_ps(_mm256_permute_ps(a, _MM_SHUFFLE(0, 0, 0, 0)), b[0], _mm256_and_ps(a, w_mask));
    const __m256 s = _mm256_fmadd_ps(_mm256_permute_ps(a, _MM_SHUFFLE(2, 2, 2, 2)), b[2],
                                     _mm256_mul_ps(_mm256_permute_ps(a, _MM_SHUFFLE(1, 1, 1, 1)), b[1]));
    rows[i] = _mm256_add_ps(r, s);
  }
  for (int i = 0; i < 3; ++i) store_lanes(rows[i], out_lo.m + 4 * i, out_hi.m + 4 * i);
}

// sse::slerp_keys4 for eight tracks, lane for lane its operations in its
// order, so the same quaternions: inline into POSECAST_AVX2_EXACT callers
// only (an FMA would round differently). Lanes 0..3 take tracks 0..3 and
// lanes 4..7 tracks 4..7, so u[] loads as it is and each 128-bit lane is a
// four-track transpose.
POSECAST_AVX2_INLINE void slerp_keys8(const QuatKey* const first[8], const float u[8], Transform* out) {
  __m256 theta = load_lanes(&first[0]->theta, &first[4]->theta), sinc_inv = load_lanes(&first[1]->theta, &first[5]->theta),
         h2 = load_lanes(&first[2]->theta, &first[6]->theta), h3 = load_lanes(&first[3]->theta, &first[7]->theta);
  transpose_lanes(theta, sinc_inv, h2, h3);  // rows: theta, sinc_inv, padding, padding
  __m256 ax = load_lanes(&first[0]->value.x, &first[4]->value.x), ay = load_lanes(&first[1]->value.x, &first[5]->value.x),
         az = load_lanes(&first[2]->value.x, &first[6]->value.x), aw = load_lanes(&first[3]->value.x, &first[7]->value.x);
  transpose_lanes(ax, ay, az, aw);
  __m256 bx = load_lanes(&first[0][1].value.x, &first[4][1].value.x),
         by = load_lanes(&first[1][1].value.x, &first[5][1].value.x),
         bz = load_lanes(&first[2][1].value.x, &first[6][1].value.x),
         bw = load_lanes(&first[3][1].value.x, &first[7][1].value.x);
  transpose_lanes(bx, by, bz, bw);
  const __m256 ub = _mm256_loadu_ps(u), ua = _mm256_set1_ps(1.0f) - ub;
  auto weight = [&](__m256 uu) POSECAST_AVX2_EXACT {  // EXACT: a lambda not inlined keeps its own flags
    const __m256 x = uu * theta, s = x * x;
    __m256 p = _mm256_set1_ps(1.0f / 362880);
    p = p * s + _mm256_set1_ps(-1.0f / 5040);
    p = p * s + _mm256_set1_ps(1.0f / 120);
    p = p * s + _mm256_set1_ps(-1.0f / 6);
    p = p * s + _mm256_set1_ps(1.0f);
    return p * uu * sinc_inv;
  };
  const __m256 wa = weight(ua), wb = weight(ub);
  __m256 qx = wa * ax + wb * bx, qy = wa * ay + wb * by, qz = wa * az + wb * bz, qw = wa * aw + wb * bw;
  transpose_lanes(qx, qy, qz, qw);
  const __m256 q[4] = {qx, qy, qz, qw};
  for (int k = 0; k < 4; ++k) {
    _mm_storeu_ps(&out[k].rotation.x, _mm256_castps256_ps128(q[k]));
    _mm_storeu_ps(&out[k + 4].rotation.x, _mm256_extractf128_ps(q[k], 1));
  }
}

// The TRS_Q codec's kernels for eight nodes (lane j: node j), the SSE
// kernels' operations lane for lane (see simd_sse.h for what each matches in
// the scalar codec). Inline into POSECAST_AVX2_EXACT callers only.
POSECAST_AVX2_INLINE __m256 select(__m256 mask, __m256 a, __m256 b) { return _mm256_blendv_ps(b, a, mask); }
POSECAST_AVX2_INLINE __m256i select(__m256i mask, __m256i a, __m256i b) {
  return _mm256_blendv_epi8(b, a, mask);
}
POSECAST_AVX2_INLINE __m256i min_u32(__m256i q, __m256i top) {
  return select(_mm256_or_si256(_mm256_cmpgt_epi32(q, top), _mm256_cmpgt_epi32(_mm256_setzero_si256(), q)), top, q);
}

struct SmallestThree8 {
  __m256i largest;
  __m256i c[3];
};
POSECAST_AVX2_INLINE SmallestThree8 smallest_three8(const Transform* t, float scale, float bias, float steps) {
  const float* f = &t->rotation.x;
  __m256 x = load_lanes(f, f + 40), y = load_lanes(f + 10, f + 50), z = load_lanes(f + 20, f + 60),
         w = load_lanes(f + 30, f + 70);
  transpose_lanes(x, y, z, w);
  const __m256 inv_len = _mm256_set1_ps(1.0f) / _mm256_sqrt_ps(x * x + y * y + z * z + w * w);
  x = x * inv_len, y = y * inv_len, z = z * inv_len, w = w * inv_len;
  const __m256 abs_mask = _mm256_castsi256_ps(_mm256_set1_epi32(0x7FFFFFFF));
  const __m256 ax = _mm256_and_ps(x, abs_mask), ay = _mm256_and_ps(y, abs_mask), az = _mm256_and_ps(z, abs_mask),
               aw = _mm256_and_ps(w, abs_mask);
  const __m256 y_wins = _mm256_cmp_ps(ay, ax, _CMP_GT_OQ), w_wins = _mm256_cmp_ps(aw, az, _CMP_GT_OQ);
  const __m256 high_wins = _mm256_cmp_ps(select(w_wins, aw, az), select(y_wins, ay, ax), _CMP_GT_OQ);
  const __m256i i01 = _mm256_and_si256(_mm256_castps_si256(y_wins), _mm256_set1_epi32(1));
  const __m256i i23 = _mm256_sub_epi32(_mm256_set1_epi32(2), _mm256_castps_si256(w_wins));
  SmallestThree8 out;
  out.largest = select(_mm256_castps_si256(high_wins), i23, i01);
  const __m256 v_largest = select(high_wins, select(w_wins, w, z), select(y_wins, y, x));
  const __m256 sign = _mm256_and_ps(_mm256_cmp_ps(v_largest, _mm256_setzero_ps(), _CMP_LT_OQ), _mm256_set1_ps(-0.0f));
  const __m256 is0 = _mm256_castsi256_ps(_mm256_cmpeq_epi32(out.largest, _mm256_setzero_si256()));
  const __m256 le1 = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(2), out.largest));
  const __m256 le2 = _mm256_castsi256_ps(_mm256_cmpgt_epi32(_mm256_set1_epi32(3), out.largest));
  const __m256 others[3] = {select(is0, y, x), select(le1, z, y), select(le2, w, z)};
  const __m256 vscale = _mm256_set1_ps(scale), vbias = _mm256_set1_ps(bias), vsteps = _mm256_set1_ps(steps);
  for (int k = 0; k < 3; ++k) {
    const __m256 v = _mm256_xor_ps(others[k] * vscale, sign) + vbias;
    out.c[k] = _mm256_cvttps_epi32(_mm256_min_ps(_mm256_max_ps(v, _mm256_setzero_ps()), vsteps));
  }
  return out;
}

POSECAST_AVX2_INLINE void fixed_point8(const __m256 axis[3], const double lo[3], const double scale[3], double steps,
                                       __m256i out[3]) {
  const __m256d half = _mm256_set1_pd(0.5), zero = _mm256_setzero_pd(), top = _mm256_set1_pd(steps);
  for (int a = 0; a < 3; ++a) {
    const __m256d vlo = _mm256_set1_pd(lo[a]), vscale = _mm256_set1_pd(scale[a]);
    auto encode4 = [&](__m128 four) POSECAST_AVX2_EXACT {  // EXACT: a lambda not inlined keeps its own flags
      const __m256d v = _mm256_add_pd(_mm256_mul_pd(_mm256_sub_pd(_mm256_cvtps_pd(four), vlo), vscale), half);
      return _mm256_cvttpd_epi32(_mm256_min_pd(_mm256_max_pd(v, zero), top));
    };
    out[a] = _mm256_set_m128i(encode4(_mm256_extractf128_ps(axis[a], 1)), encode4(_mm256_castps256_ps128(axis[a])));
  }
}

// rows[k]: node k's quaternion in the low lane, node k + 4's in the high one.
POSECAST_AVX2_INLINE void decode_smallest_three8(__m256i largest, const __m256i c[3], unsigned bits, __m256 rows[4]) {
  const __m256i top = _mm256_set1_epi32(int((1u << bits) - 1));
  const __m256 steps = _mm256_set1_ps(float((1u << bits) - 1)), range = _mm256_set1_ps(0.70710678118654752f);
  const __m256 two_range = _mm256_set1_ps(2 * 0.70710678118654752f);
  __m256 o[3];
  for (int k = 0; k < 3; ++k) o[k] = _mm256_cvtepi32_ps(min_u32(c[k], top)) / steps * two_range - range;
  const __m256 sum = o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
  const __m256 big = _mm256_sqrt_ps(_mm256_max_ps(_mm256_set1_ps(1.0f) - sum, _mm256_setzero_ps()));
  auto is = [&largest](int i) POSECAST_AVX2 {
    return _mm256_castsi256_ps(_mm256_cmpeq_epi32(largest, _mm256_set1_epi32(i)));
  };
  const __m256 l0 = is(0), l1 = is(1), l2 = is(2), l3 = is(3);
  __m256 x = select(l0, big, o[0]);
  __m256 y = select(l0, o[0], select(l1, big, o[1]));
  __m256 z = select(_mm256_or_ps(l0, l1), o[1], select(l2, big, o[2]));
  __m256 w = select(l3, big, o[2]);
  const __m256 inv_len = _mm256_set1_ps(1.0f) / _mm256_sqrt_ps(x * x + y * y + z * z + w * w);
  x = x * inv_len, y = y * inv_len, z = z * inv_len, w = w * inv_len;
  const __m256 flip = _mm256_and_ps(_mm256_cmp_ps(w, _mm256_setzero_ps(), _CMP_LT_OQ), _mm256_set1_ps(-0.0f));
  x = _mm256_xor_ps(x, flip), y = _mm256_xor_ps(y, flip), z = _mm256_xor_ps(z, flip), w = _mm256_xor_ps(w, flip);
  transpose_lanes(x, y, z, w);
  rows[0] = x, rows[1] = y, rows[2] = z, rows[3] = w;
}

POSECAST_AVX2_INLINE __m256 decode_fixed8(__m256i q, __m256i top, __m256d top_d, __m256d lo, __m256d range) {
  const __m256i k = min_u32(q, top);
  auto decode4 = [&](__m128i four) POSECAST_AVX2_EXACT { return _mm256_cvtpd_ps(lo + _mm256_cvtepi32_pd(four) / top_d * range); };
  return _mm256_set_m128(decode4(_mm256_extracti128_si256(k, 1)), decode4(_mm256_castsi256_si128(k)));
}

// proto::float_to_half on eight floats, bit for bit, one binary16 per 32-bit
// lane: F16C rounds to nearest even and overflows to infinity as it does,
// but keeps a NaN's payload, where float_to_half gives the quiet NaN 0x7E00
// with the sign.
POSECAST_AVX2_INLINE __m256i float_to_half8(__m256 f) {
  const __m256i h = _mm256_cvtepu16_epi32(_mm256_cvtps_ph(f, _MM_FROUND_TO_NEAREST_INT | _MM_FROUND_NO_EXC));
  const __m256i sign = _mm256_and_si256(_mm256_srli_epi32(_mm256_castps_si256(f), 16), _mm256_set1_epi32(0x8000));
  const __m256 nan = _mm256_cmp_ps(f, f, _CMP_UNORD_Q);
  return select(_mm256_castps_si256(nan), _mm256_or_si256(sign, _mm256_set1_epi32(0x7E00)), h);
}

POSECAST_AVX2_INLINE __m256 half_to_float8(__m256i h) {
  const __m256i magnitude = _mm256_and_si256(h, _mm256_set1_epi32(0x7FFF));
  const __m256i sign = _mm256_slli_epi32(_mm256_xor_si256(h, magnitude), 16);
  const __m256i moved = _mm256_slli_epi32(magnitude, 13);
  const __m256 scaled = _mm256_mul_ps(_mm256_castsi256_ps(moved), _mm256_castsi256_ps(_mm256_set1_epi32(0x77800000)));
  const __m256i special = _mm256_cmpgt_epi32(magnitude, _mm256_set1_epi32(0x7BFF));
  const __m256i inf_nan = _mm256_or_si256(moved, _mm256_set1_epi32(0x7F800000));
  return _mm256_castsi256_ps(_mm256_or_si256(select(special, inf_nan, _mm256_castps_si256(scaled)), sign));
}

}  // namespace posecast::anim::simd::avx2
