#pragma once
// SIMD kernels: Mat34 products (math.h convention: rows of [m0 m1 m2 t]) and
// key interpolation.
// The SSE path and the scalar reference path have the same signatures and are
// both compiled and tested; POSECAST_SIMD_REF selects the scalar path for the
// jobs (simd::multiply), and tests call both explicitly. The SoA block
// kernels (simd_sse.h, simd_avx2.h) have no scalar twin of the same shape:
// the jobs' reference path is their per-joint loop, and which kernels a job
// runs at run time is simd_path() (simd_path.h).
#include "anim/math.h"
#include "anim/simd_ref.h"
#if !defined(POSECAST_SIMD_REF) && (defined(__SSE2__) || defined(_M_X64))
#include "anim/simd_sse.h"
#define POSECAST_HAVE_SSE 1
#endif

namespace posecast::anim::simd {

#if defined(POSECAST_HAVE_SSE)
inline constexpr bool kUsesSse = true;
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  sse::multiply(a, b, out);
}
[[gnu::always_inline]] inline Quat slerp_keys(const QuatKey& k0, const QuatKey& k1, float u) {
  return sse::slerp_keys(k0, k1, u);
}
#else
inline constexpr bool kUsesSse = false;
[[gnu::always_inline]] inline void multiply(const Mat34& a, const Mat34& b, Mat34& out) {
  ref::multiply(a, b, out);
}
[[gnu::always_inline]] inline Quat slerp_keys(const QuatKey& k0, const QuatKey& k1, float u) {
  return ref::slerp_keys(k0, k1, u);
}
#endif

}  // namespace posecast::anim::simd
