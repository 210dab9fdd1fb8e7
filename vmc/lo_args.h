#pragma once
// Reading and writing liblo's message arguments without UB: lo_arg is a
// union with 8-byte members, but OSC packs arguments at 4-byte offsets, so
// a member access through an lo_arg* is misaligned (UBSan says so). The
// bytes are copied instead.
#include <cstdint>
#include <cstring>

#include <lo/lo.h>

namespace posecast::vmc {

inline float arg_f(const lo_arg* a) {
  float v;
  std::memcpy(&v, a, sizeof v);
  return v;
}
inline int32_t arg_i(const lo_arg* a) {
  int32_t v;
  std::memcpy(&v, a, sizeof v);
  return v;
}
inline const char* arg_s(const lo_arg* a) { return reinterpret_cast<const char*>(a); }
inline void set_f(lo_arg* a, float v) { std::memcpy(a, &v, sizeof v); }

}  // namespace posecast::vmc
