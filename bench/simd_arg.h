#pragma once
// Benchmarks that run once per SIMD path in the same run (issue 14): the
// argument `simd` is a SimdPath value (1 = sse2, 2 = avx2), forced for the
// benchmark and restored after it; a path this CPU lacks is skipped.
#include <benchmark/benchmark.h>

#include "anim/simd_path.h"

namespace posecast::bench {

class SimdPathArg {
 public:
  // arg_index < 0: force nothing (ok() is false).
  SimdPathArg(benchmark::State& state, int arg_index) : previous_(anim::simd_path()) {
    if (arg_index < 0) return;
    const auto path = anim::SimdPath(state.range(arg_index));
    ok_ = anim::set_simd_path(path);
    if (!ok_) state.SkipWithError("SIMD path not supported on this CPU or build");
  }
  ~SimdPathArg() { anim::set_simd_path(previous_); }
  SimdPathArg(const SimdPathArg&) = delete;
  SimdPathArg& operator=(const SimdPathArg&) = delete;
  bool ok() const { return ok_; }

 private:
  anim::SimdPath previous_;
  bool ok_ = false;
};

inline constexpr int64_t kSse2Arg = int64_t(anim::SimdPath::kSse2), kAvx2Arg = int64_t(anim::SimdPath::kAvx2);

}  // namespace posecast::bench
