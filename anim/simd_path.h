#pragma once
// Which SIMD kernels the jobs run, chosen once at start-up and switchable for
// tests and benchmarks (issue 14: one binary, SSE2 baseline, AVX2+FMA where
// the CPU has both, and F16C, which the TRS_Q codec's binary16 scales use).
//
//  * kSse2: the x86-64 baseline (simd_sse.h), always available on x86-64.
//  * kAvx2: 8 joints / tracks at a time with FMA (simd_avx2.h), compiled with
//    per-function target attributes, run only when the CPU reports AVX2, FMA
//    and F16C (every AVX2 CPU so far has F16C).
//  * kReference: the scalar path (simd_ref.h); the only path of a
//    POSECAST_SIMD_REF build, and never selectable in any other.
//
// The initial path is the POSECAST_SIMD environment variable ("sse2", "avx2"
// or "auto") when it names a supported path, else the best supported one.
// Jobs read it once per Run() (a relaxed atomic load), so switching while a
// job runs on another thread is safe but takes effect at its next Run().
#include <cstdint>
#include <optional>
#include <string_view>

namespace posecast::anim {

enum class SimdPath : uint8_t { kReference, kSse2, kAvx2 };

SimdPath simd_path();
bool simd_path_supported(SimdPath path);
// The best supported path: kAvx2 if compiled in and the CPU has AVX2, FMA and F16C.
SimdPath best_simd_path();
// false (and the path unchanged) when `path` is not supported here.
bool set_simd_path(SimdPath path);

// "sse2", "avx2", "ref" or "auto" (= best_simd_path()); nullopt otherwise.
std::optional<SimdPath> parse_simd_path(std::string_view name);
const char* to_string(SimdPath path);

// Forces `path` for the scope, when supported (ok()), and restores the path
// that was current before it: tests and benchmarks that run each path.
class ScopedSimdPath {
 public:
  explicit ScopedSimdPath(SimdPath path) : previous_(simd_path()), ok_(set_simd_path(path)) {}
  ~ScopedSimdPath() { set_simd_path(previous_); }
  ScopedSimdPath(const ScopedSimdPath&) = delete;
  ScopedSimdPath& operator=(const ScopedSimdPath&) = delete;
  bool ok() const { return ok_; }

 private:
  SimdPath previous_;
  bool ok_;
};

}  // namespace posecast::anim
