#pragma once
// SSE kernels (x86 SSE2). Only this header uses intrinsics.
#include <immintrin.h>

#include <cstddef>
#include <cstdint>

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

// Three floats (x, y, z, 0) and back, without touching the fourth: the
// next field, or the next object, is not this one's.
[[gnu::always_inline]] inline __m128 load3(const float* p) {
  return _mm_movelh_ps(_mm_loadl_pi(_mm_setzero_ps(), reinterpret_cast<const __m64*>(p)), _mm_load_ss(p + 2));
}
[[gnu::always_inline]] inline void store3(float* p, __m128 v) {
  _mm_storel_pi(reinterpret_cast<__m64*>(p), v);
  _mm_store_ss(p + 2, _mm_movehl_ps(v, v));
}

// a (1 - u) + b u for two adjacent Vec3 keys (a at p, b at p + 3), per lane
// the scalar lerp's operations in its order (sampling.cpp), so the same
// floats (1 - u is subtracted in a register so that u is broadcast once, from
// memory where AVX allows). Both loads stay inside the six floats: b is read
// from p + 2.
// lerp_keys3 gives the coordinates in lanes 0..2, lerp_keys3_high in lanes
// 1..3 (for a store that ends where the Vec3 ends); the other lane is not a
// coordinate.
[[gnu::always_inline]] inline __m128 lerp_keys3(const float* p, float u) {
  const __m128 a = _mm_loadu_ps(p);
  const __m128 from_az = _mm_loadu_ps(p + 2);
  const __m128 b = _mm_shuffle_ps(from_az, from_az, _MM_SHUFFLE(3, 3, 2, 1));
  const __m128 vu = _mm_set1_ps(u);
  return a * (_mm_set1_ps(1.0f) - vu) + b * vu;
}
[[gnu::always_inline]] inline __m128 lerp_keys3_high(const float* p, float u) {
  const __m128 to_bx = _mm_loadu_ps(p);
  const __m128 a = _mm_shuffle_ps(to_bx, to_bx, _MM_SHUFFLE(2, 1, 0, 0));
  const __m128 b = _mm_loadu_ps(p + 2);
  const __m128 vu = _mm_set1_ps(u);
  return a * (_mm_set1_ps(1.0f) - vu) + b * vu;
}

// mask ? a : b, lane by lane (masks from compares: all ones or all zeros).
[[gnu::always_inline]] inline __m128 select(__m128 mask, __m128 a, __m128 b) {
  return _mm_or_ps(_mm_and_ps(mask, a), _mm_andnot_ps(mask, b));
}
[[gnu::always_inline]] inline __m128i select(__m128i mask, __m128i a, __m128i b) {
  return _mm_or_si128(_mm_and_si128(mask, a), _mm_andnot_si128(mask, b));
}

// Smallest-three quantisation (proto's TRS_Q, PROTOCOL.md §6) of the
// rotations of four transforms, lane for lane the arithmetic of the scalar
// proto::encode_smallest_three: the same float operations in the same order
// (sqrt and division are correctly rounded in both), ties to the lower index,
// the sign folded into the product, so the integers are the scalar ones (NaN
// and infinite components included: clamped alike).
// scale = steps / (2 * range), bias = steps / 2 + 1/2, both per frame.
struct SmallestThree4 {
  __m128i largest;
  __m128i c[3];  // c[k], lane j: joint j's k-th of the other three components
};
[[gnu::always_inline]] inline SmallestThree4 smallest_three4(const Transform* t, float scale, float bias, float steps) {
  SmallestThree4 out;
  const float* f = &t->rotation.x;
  __m128 x = _mm_loadu_ps(f), y = _mm_loadu_ps(f + 10), z = _mm_loadu_ps(f + 20), w = _mm_loadu_ps(f + 30);
  _MM_TRANSPOSE4_PS(x, y, z, w);
  const __m128 inv_len = _mm_div_ps(_mm_set1_ps(1.0f), _mm_sqrt_ps(x * x + y * y + z * z + w * w));
  x = x * inv_len, y = y * inv_len, z = z * inv_len, w = w * inv_len;
  const __m128 abs_mask = _mm_castsi128_ps(_mm_set1_epi32(0x7FFFFFFF));
  const __m128 ax = _mm_and_ps(x, abs_mask), ay = _mm_and_ps(y, abs_mask), az = _mm_and_ps(z, abs_mask),
               aw = _mm_and_ps(w, abs_mask);
  // The two pairs' winners, then the winner of the winners (strictly greater wins: ties to the lower index).
  const __m128 y_wins = _mm_cmpgt_ps(ay, ax), w_wins = _mm_cmpgt_ps(aw, az);
  const __m128 a01 = select(y_wins, ay, ax), a23 = select(w_wins, aw, az);
  const __m128 high_wins = _mm_cmpgt_ps(a23, a01);
  const __m128i i01 = _mm_and_si128(_mm_castps_si128(y_wins), _mm_set1_epi32(1));
  const __m128i i23 = _mm_sub_epi32(_mm_set1_epi32(2), _mm_castps_si128(w_wins));  // 2 or 3
  const __m128i largest = _mm_castps_si128(select(high_wins, _mm_castsi128_ps(i23), _mm_castsi128_ps(i01)));
  out.largest = largest;
  // The largest's sign: v[largest] < 0, as a sign bit to flip the others'
  // products. A compare, not v's sign bit: a quaternion whose squared length
  // underflows to 0 has 0 * inf = NaN components, negative NaNs on x86, and
  // the scalar test says no.
  const __m128 v_largest = select(high_wins, select(w_wins, w, z), select(y_wins, y, x));
  const __m128 sign = _mm_and_ps(_mm_cmplt_ps(v_largest, _mm_setzero_ps()), _mm_set1_ps(-0.0f));
  // Others in index order: c0 = largest == 0 ? y : x, c1 = largest <= 1 ? z : y, c2 = largest <= 2 ? w : z.
  const __m128 is0 = _mm_castsi128_ps(_mm_cmpeq_epi32(largest, _mm_setzero_si128()));
  const __m128 le1 = _mm_castsi128_ps(_mm_cmplt_epi32(largest, _mm_set1_epi32(2)));
  const __m128 le2 = _mm_castsi128_ps(_mm_cmplt_epi32(largest, _mm_set1_epi32(3)));
  const __m128 others[3] = {select(is0, y, x), select(le1, z, y), select(le2, w, z)};
  const __m128 vscale = _mm_set1_ps(scale), vbias = _mm_set1_ps(bias), vsteps = _mm_set1_ps(steps);
  for (int k = 0; k < 3; ++k) {
    const __m128 v = _mm_xor_ps(others[k] * vscale, sign) + vbias;  // v * (+-scale) + bias
    const __m128 clamped = _mm_min_ps(_mm_max_ps(v, _mm_setzero_ps()), vsteps);
    out.c[k] = _mm_cvttps_epi32(clamped);
  }
  return out;
}

// Fixed-point translations of four transforms (proto's TRS_Q translation
// codec), lane for lane proto::encode_fixed_scaled: in double,
// min(steps, max(0, (v - lo) * scale + 0.5)) truncated, with the same
// operations in the same order (maxpd/minpd pick as std::max/min do here,
// NaN included), so the integers are the scalar ones. axis[a], lane j: joint
// j's coordinate a.
[[gnu::always_inline]] inline void fixed_point4(const __m128 axis[3], const double lo[3], const double scale[3],
                                                double steps, __m128i out[3]) {
  const __m128d half = _mm_set1_pd(0.5), zero = _mm_setzero_pd(), top = _mm_set1_pd(steps);
  for (int a = 0; a < 3; ++a) {
    const __m128d vlo = _mm_set1_pd(lo[a]), vscale = _mm_set1_pd(scale[a]);
    auto encode2 = [&](__m128 two_in_low) {
      const __m128d v = _mm_add_pd(_mm_mul_pd(_mm_sub_pd(_mm_cvtps_pd(two_in_low), vlo), vscale), half);
      return _mm_cvttpd_epi32(_mm_min_pd(_mm_max_pd(v, zero), top));  // two int32 in the low half
    };
    out[a] = _mm_unpacklo_epi64(encode2(axis[a]), encode2(_mm_movehl_ps(axis[a], axis[a])));
  }
}

// min(q, top) for unsigned q, top < 2^31: q above top, or above 2^31
// (negative as int32), gives top.
[[gnu::always_inline]] inline __m128i min_u32(__m128i q, __m128i top) {
  return select(_mm_or_si128(_mm_cmpgt_epi32(q, top), _mm_cmplt_epi32(q, _mm_setzero_si128())), top, q);
}

// The inverse (proto::decode_smallest_three) for four quaternions, lane for
// lane its float operations in its order: each stored component
// min(c, top) / steps * (2 range) - range, the largest sqrt(max(0, 1 - sum
// of the others' squares in index order)), then normalised (1 / length) and
// flipped to w >= 0. largest's lanes hold 0..3; rows gets the four
// quaternions (x, y, z, w), one per register.
[[gnu::always_inline]] inline void decode_smallest_three4(__m128i largest, const __m128i c[3], unsigned bits,
                                                          __m128 rows[4]) {
  const __m128i top = _mm_set1_epi32(int((1u << bits) - 1));
  const __m128 steps = _mm_set1_ps(float((1u << bits) - 1)), range = _mm_set1_ps(0.70710678118654752f);
  const __m128 two_range = _mm_set1_ps(2 * 0.70710678118654752f);
  __m128 o[3];
  for (int k = 0; k < 3; ++k) o[k] = _mm_cvtepi32_ps(min_u32(c[k], top)) / steps * two_range - range;
  const __m128 sum = o[0] * o[0] + o[1] * o[1] + o[2] * o[2];
  const __m128 big = _mm_sqrt_ps(_mm_max_ps(_mm_set1_ps(1.0f) - sum, _mm_setzero_ps()));
  auto is = [&largest](int i) { return _mm_castsi128_ps(_mm_cmpeq_epi32(largest, _mm_set1_epi32(i))); };
  const __m128 l0 = is(0), l1 = is(1), l2 = is(2), l3 = is(3);
  __m128 x = select(l0, big, o[0]);
  __m128 y = select(l0, o[0], select(l1, big, o[1]));
  __m128 z = select(_mm_or_ps(l0, l1), o[1], select(l2, big, o[2]));
  __m128 w = select(l3, big, o[2]);
  const __m128 inv_len = _mm_set1_ps(1.0f) / _mm_sqrt_ps(x * x + y * y + z * z + w * w);
  x = x * inv_len, y = y * inv_len, z = z * inv_len, w = w * inv_len;
  const __m128 flip = _mm_and_ps(_mm_cmplt_ps(w, _mm_setzero_ps()), _mm_set1_ps(-0.0f));  // w < 0: q -> -q
  x = _mm_xor_ps(x, flip), y = _mm_xor_ps(y, flip), z = _mm_xor_ps(z, flip), w = _mm_xor_ps(w, flip);
  _MM_TRANSPOSE4_PS(x, y, z, w);
  rows[0] = x, rows[1] = y, rows[2] = z, rows[3] = w;
}

// proto::decode_fixed for four values of one axis with hi > lo, lane for lane
// its double operations in its order: lo + min(q, top) / top * (hi - lo),
// rounded once to float. range = double(hi) - double(lo).
[[gnu::always_inline]] inline __m128 decode_fixed4(__m128i q, __m128i top, __m128d top_d, __m128d lo, __m128d range) {
  const __m128i k = min_u32(q, top);  // < 2^24: the signed conversion is exact
  auto decode2 = [&](__m128i two_in_low) { return _mm_cvtpd_ps(lo + _mm_cvtepi32_pd(two_in_low) / top_d * range); };
  return _mm_movelh_ps(decode2(k), decode2(_mm_unpackhi_epi64(k, k)));
}

// proto::half_to_float for four binary16 values (the low 16 bits of each
// lane, the rest zero), bit for bit on every input: exponent and mantissa
// moved to binary32's places and multiplied by 2^112, which rebiases normal
// values and turns subnormal halves (subnormal floats here) into the same
// values exactly; exponent 31 (infinity, NaN) becomes 255 with the mantissa
// kept. Needs denormals not flushed (the default MXCSR).
[[gnu::always_inline]] inline __m128 half_to_float4(__m128i h) {
  const __m128i magnitude = _mm_and_si128(h, _mm_set1_epi32(0x7FFF));
  const __m128i sign = _mm_slli_epi32(_mm_xor_si128(h, magnitude), 16);
  const __m128i moved = _mm_slli_epi32(magnitude, 13);
  const __m128 scaled = _mm_mul_ps(_mm_castsi128_ps(moved), _mm_castsi128_ps(_mm_set1_epi32(0x77800000)));  // 2^112
  const __m128i special = _mm_cmpgt_epi32(magnitude, _mm_set1_epi32(0x7BFF));
  const __m128i inf_nan = _mm_or_si128(moved, _mm_set1_epi32(0x7F800000));
  return _mm_castsi128_ps(_mm_or_si128(select(special, inf_nan, _mm_castps_si128(scaled)), sign));
}

// out = a * b: per row three broadcasts, three multiplies, three adds, one mask.
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  multiply_rows(a, load_rows(b), out);
}

// slerp_keys for four LINEAR rotation tracks, one track per lane: the same
// operations in the same order as slerp_keys per lane (so the same
// quaternions), but two Taylor polynomials for four tracks instead of four
// half-used ones. first[k] points at track k's key c (key c + 1 follows it,
// clip.h); writes out[k].rotation.
[[gnu::always_inline]] inline void slerp_keys4(const QuatKey* const first[4], const float u[4], Transform* out) {
  __m128 theta = _mm_load_ps(&first[0]->theta), sinc_inv = _mm_load_ps(&first[1]->theta),
         h2 = _mm_load_ps(&first[2]->theta), h3 = _mm_load_ps(&first[3]->theta);
  _MM_TRANSPOSE4_PS(theta, sinc_inv, h2, h3);  // rows: theta, sinc_inv, padding, padding
  __m128 ax = _mm_load_ps(&first[0]->value.x), ay = _mm_load_ps(&first[1]->value.x),
         az = _mm_load_ps(&first[2]->value.x), aw = _mm_load_ps(&first[3]->value.x);
  _MM_TRANSPOSE4_PS(ax, ay, az, aw);
  __m128 bx = _mm_load_ps(&first[0][1].value.x), by = _mm_load_ps(&first[1][1].value.x),
         bz = _mm_load_ps(&first[2][1].value.x), bw = _mm_load_ps(&first[3][1].value.x);
  _MM_TRANSPOSE4_PS(bx, by, bz, bw);
  const __m128 ub = _mm_loadu_ps(u), ua = _mm_set1_ps(1.0f) - ub;
  auto weight = [&](__m128 uu) {
    const __m128 x = uu * theta, s = x * x;
    __m128 p = _mm_set1_ps(1.0f / 362880);
    p = p * s + _mm_set1_ps(-1.0f / 5040);
    p = p * s + _mm_set1_ps(1.0f / 120);
    p = p * s + _mm_set1_ps(-1.0f / 6);
    p = p * s + _mm_set1_ps(1.0f);
    return p * uu * sinc_inv;
  };
  const __m128 wa = weight(ua), wb = weight(ub);
  __m128 qx = wa * ax + wb * bx, qy = wa * ay + wb * by, qz = wa * az + wb * bz, qw = wa * aw + wb * bw;
  _MM_TRANSPOSE4_PS(qx, qy, qz, qw);
  _mm_storeu_ps(&out[0].rotation.x, qx);
  _mm_storeu_ps(&out[1].rotation.x, qy);
  _mm_storeu_ps(&out[2].rotation.x, qz);
  _mm_storeu_ps(&out[3].rotation.x, qw);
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
