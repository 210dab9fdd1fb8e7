#pragma once
// Benchmarks that run once per SIMD path in the same run (issue 14): the
// argument `simd` is a SimdPath value (1 = sse2, 2 = avx2), forced for the
// benchmark and restored after it; a path this CPU lacks is skipped.
#include <optional>

#include <benchmark/benchmark.h>

#include "anim/simd_path.h"

namespace posecast::bench {

class SimdPathArg {
 public:
  // arg_index < 0: force nothing (ok() is false).
  SimdPathArg(benchmark::State& state, int arg_index) {
    if (arg_index < 0) return;
    forced_.emplace(anim::SimdPath(state.range(arg_index)));
    if (!forced_->ok()) state.SkipWithError("SIMD path not supported on this CPU or build");
  }
  bool ok() const { return forced_ && forced_->ok(); }

 private:
  std::optional<anim::ScopedSimdPath> forced_;
};

inline constexpr int64_t kSse2Arg = int64_t(anim::SimdPath::kSse2), kAvx2Arg = int64_t(anim::SimdPath::kAvx2);

}  // namespace posecast::bench
