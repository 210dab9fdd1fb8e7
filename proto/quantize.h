#pragma once
// TRS_Q scalar codecs (PROTOCOL.md "TRS_Q"): smallest-three rotations, fixed
// point translations within announced bounds, IEEE half-float scales.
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
// so no sign bit is needed.
SmallestThree encode_smallest_three(anim::Quat q, unsigned bits);
// Always returns a unit quaternion with w >= 0.
anim::Quat decode_smallest_three(const SmallestThree& s, unsigned bits);

// v in [lo, hi] -> [0, 2^bits - 1]; values outside are clamped.
uint32_t encode_fixed(float v, float lo, float hi, unsigned bits);
float decode_fixed(uint32_t q, float lo, float hi, unsigned bits);

uint16_t float_to_half(float f);  // round to nearest even; overflow -> inf
float half_to_float(uint16_t h);

}  // namespace posecast::proto
