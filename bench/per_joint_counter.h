#pragma once
// The counter every benchmark here reports: time per joint (s_per_joint,
// shown with an SI prefix: 20n = 20 ns), from the joints one iteration handles.
#include <cstddef>

#include <benchmark/benchmark.h>

namespace posecast::bench {

inline void set_per_joint_time(benchmark::State& state, std::size_t joints_per_iteration) {
  state.counters["s_per_joint"] = benchmark::Counter(double(joints_per_iteration) * double(state.iterations()),
                                                     benchmark::Counter::kIsRate | benchmark::Counter::kInvert);
}

}  // namespace posecast::bench
