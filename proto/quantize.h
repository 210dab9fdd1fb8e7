#pragma once
// TRS_Q scalar codecs (PROTOCOL.md "TRS_Q"): smallest-three rotations, fixed
// point translations within announced bounds, IEEE half-float scales.
#include <algorithm>
#include <cmath>
#include <cstdint>

#include "anim/math.h"

namespace posecast::proto {

inline constexpr unsigned kDefaultRotationBits = 15;     // per component, 3 per rotation
inline constexpr unsigned kDefaultTranslationBits = 16;  // per axis
inline constexpr unsigned kMinRotationBits = 8, kMaxRotationBits = 20;
inline constexpr unsigned kMinTranslationBits = 8, kMaxTranslationBits = 24;
inline constexpr float kSmallestThreeRange = 0.70710678118654752f;  // 1/sqrt(2)

struct SmallestThree {
  uint32_t largest = 0;  // index 0..3 of the component of largest magnitude (x, y, z, w)
  uint32_t c[3] = {};    // the other three, in index order, quantized
};

// q is made unit and flipped so the largest component is positive (q ~ -q),
// so no sign bit is needed. Inline and branch-light: it runs per joint per tick.
inline SmallestThree encode_smallest_three(anim::Quat q, unsigned bits) {
  static constexpr uint8_t kOthers[4][3] = {{1, 2, 3}, {0, 2, 3}, {0, 1, 3}, {0, 1, 2}};
  const float inv_len = 1.0f / std::sqrt(q.x * q.x + q.y * q.y + q.z * q.z + q.w * q.w);
  const float v[4] = {q.x * inv_len, q.y * inv_len, q.z * inv_len, q.w * inv_len};
  const float a[4] = {std::fabs(v[0]), std::fabs(v[1]), std::fabs(v[2]), std::fabs(v[3])};
  // Ties go to the lower index (PROTOCOL.md).
  const uint32_t i01 = a[1] > a[0] ? 1 : 0, i23 = a[3] > a[2] ? 3 : 2;
  const uint32_t largest = a[i23] > a[i01] ? i23 : i01;
  const float sign = v[largest] < 0 ? -1.0f : 1.0f;
  const float steps = float((1u << bits) - 1);
  const float scale = sign * steps / (2 * kSmallestThreeRange);
  const float bias = steps * 0.5f + 0.5f;  // (c + range) / (2 range) * steps, rounded
  SmallestThree s;
  s.largest = largest;
  for (int k = 0; k < 3; ++k) {
    // min(max()), not std::clamp: NaN goes to 0, as the SIMD paths' maxps gives (clamp passes it through).
    const float c = std::min(steps, std::max(0.0f, v[kOthers[largest][k]] * scale + bias));
    s.c[k] = uint32_t(c);
  }
  return s;
}
// Always returns a unit quaternion with w >= 0.
anim::Quat decode_smallest_three(const SmallestThree& s, unsigned bits);

// v in [lo, hi] -> [0, steps], steps = 2^bits - 1, with the scale
// steps / (hi - lo) precomputed (0 when hi <= lo); values outside are clamped
// (NaN to 0). The TRS_Q encoder calls this once per axis with per-frame
// constants. In double, rounding moves k's midpoints by under 2^-28 of a step
// even at 24 bits, so the decode lies within the half step PROTOCOL.md states;
// in float the product near 2^16 steps is off by up to 0.4 % of a step.
inline uint32_t encode_fixed_scaled(float v, double lo, double scale, double steps) {
  return uint32_t(std::min(steps, std::max(0.0, (double(v) - lo) * scale + 0.5)));
}
inline double fixed_scale(double lo, double hi, double steps) { return hi > lo ? steps / (hi - lo) : 0.0; }
// The same computing the constants (for tests and single values).
inline uint32_t encode_fixed(float v, float lo, float hi, unsigned bits) {
  const double steps = double((1u << bits) - 1);
  return encode_fixed_scaled(v, lo, fixed_scale(lo, hi, steps), steps);
}
// PROTOCOL.md's lo + k / (2^bits - 1) * (hi - lo) in double, rounded once to
// the nearest float.
float decode_fixed(uint32_t q, float lo, float hi, unsigned bits);

uint16_t float_to_half(float f);  // round to nearest even; overflow -> inf
float half_to_float(uint16_t h);

}  // namespace posecast::proto
