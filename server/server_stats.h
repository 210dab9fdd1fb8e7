#pragma once
// ServerStats: counters shared by the tick thread, the I/O thread and the
// stats readers. Every field is an atomic written by one thread; the tick
// thread closes a window every `window_ticks` and publishes its summary, so
// readers never touch the live histograms.
#include <atomic>
#include <cstdint>

namespace posecast::server {

struct ServerStats {
  // Totals.
  std::atomic<uint64_t> ticks{0}, late_ticks{0}, skipped_ticks{0};
  std::atomic<uint64_t> frames_sent{0}, bytes_sent{0}, dropped_frames{0};  // I/O thread
  std::atomic<uint32_t> clients{0};                                        // I/O thread
  // Last complete window (tick thread).
  std::atomic<double> tick_us_p50{0}, tick_us_p99{0}, tick_us_max{0}, tick_jitter_us_p99{0};
  std::atomic<double> frames_per_s{0}, bytes_per_s{0}, cpu_us_per_tick{0};
  // Since the last reset (stats request with "reset": true), for load tests:
  // published by the tick thread every few ticks.
  std::atomic<bool> reset_requested{false};
  std::atomic<uint64_t> sr_ticks{0}, sr_late{0}, sr_skipped{0};
  std::atomic<double> sr_tick_us_p50{0}, sr_tick_us_p99{0}, sr_tick_us_max{0}, sr_jitter_us_p99{0};
};

}  // namespace posecast::server
