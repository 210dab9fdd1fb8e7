#include "proto/quantize.h"

#include <algorithm>
#include <bit>
#include <cmath>

namespace posecast::proto {

namespace {

float dequantize_unit(uint32_t q, float range, unsigned bits) {
  const float steps = float((1u << bits) - 1);
  return float(std::min<uint32_t>(q, (1u << bits) - 1)) / steps * (2 * range) - range;
}

}  // namespace

anim::Quat decode_smallest_three(const SmallestThree& s, unsigned bits) {
  float v[4];
  float sum = 0;
  for (uint32_t i = 0, k = 0; i < 4; ++i) {
    if (i == (s.largest & 3)) continue;
    v[i] = dequantize_unit(s.c[k++], kSmallestThreeRange, bits);
    sum += v[i] * v[i];
  }
  v[s.largest & 3] = std::sqrt(std::max(0.0f, 1.0f - sum));
  return anim::canonical(anim::normalize(anim::Quat{v[0], v[1], v[2], v[3]}));
}

float decode_fixed(uint32_t q, float lo, float hi, unsigned bits) {
  if (!(hi > lo)) return lo;
  const uint32_t top = (1u << bits) - 1;
  return float(double(lo) + double(std::min(q, top)) / double(top) * (double(hi) - double(lo)));
}

uint16_t float_to_half(float f) {
  const uint32_t x = std::bit_cast<uint32_t>(f);
  const uint32_t sign = (x >> 16) & 0x8000u;
  const uint32_t exp = (x >> 23) & 0xFFu;
  uint32_t mant = x & 0x7FFFFFu;
  if (exp == 0xFF) return uint16_t(sign | 0x7C00u | (mant ? 0x200u : 0));  // inf / nan
  const int e = int(exp) - 127 + 15;
  if (e >= 31) return uint16_t(sign | 0x7C00u);  // overflow -> inf
  if (e <= 0) {                                  // subnormal half or zero
    if (e < -10) return uint16_t(sign);
    mant |= 0x800000u;
    const uint32_t shift = uint32_t(14 - e);
    uint32_t h = mant >> shift;
    const uint32_t rem = mant & ((1u << shift) - 1), half = 1u << (shift - 1);
    if (rem > half || (rem == half && (h & 1))) ++h;
    return uint16_t(sign | h);
  }
  uint32_t h = (uint32_t(e) << 10) | (mant >> 13);
  const uint32_t rem = mant & 0x1FFFu;
  if (rem > 0x1000u || (rem == 0x1000u && (h & 1))) ++h;  // may carry into the exponent: still right
  return uint16_t(sign | h);
}

float half_to_float(uint16_t h) {
  const uint32_t sign = uint32_t(h & 0x8000u) << 16;
  const uint32_t exp = (h >> 10) & 0x1Fu;
  const uint32_t mant = h & 0x3FFu;
  if (exp == 0) {
    const float v = std::ldexp(float(mant), -24);
    return sign ? -v : v;
  }
  if (exp == 31) return std::bit_cast<float>(sign | 0x7F800000u | (mant << 13));
  return std::bit_cast<float>(sign | ((exp + 112) << 23) | (mant << 13));
}

}  // namespace posecast::proto
