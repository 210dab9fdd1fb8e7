#pragma once
// ServerStats: counters shared by the tick thread, the I/O thread and the
// stats readers. Every field is an atomic written by one thread; the tick
// thread closes a window every `window_ticks` and publishes its summary, so
// readers never touch the live histograms.
#include <array>
#include <atomic>
#include <cstdint>

namespace posecast::server {

// Tick work time since start, in cumulative-from-zero buckets for
// Prometheus (GET /metrics): upper bounds in microseconds, the last +Inf.
// Bounds span 24..240 Hz periods (4.2..41.7 ms) around their halves.
inline constexpr std::array<uint64_t, 12> kTickBucketBoundsUs = {100,  250,   500,   1000,  2000,  4000,
                                                                 8000, 12500, 16667, 25000, 41667, 100000};

struct TickHistogram {
  std::array<std::atomic<uint64_t>, kTickBucketBoundsUs.size() + 1> counts{};  // per bucket, not cumulative
  std::atomic<uint64_t> sum_us{0};
  void add(uint64_t us) {  // tick thread only: one writer, so no read-modify-write
    std::size_t b = 0;
    while (b < kTickBucketBoundsUs.size() && us > kTickBucketBoundsUs[b]) ++b;
    counts[b].store(counts[b].load(std::memory_order_relaxed) + 1, std::memory_order_relaxed);
    sum_us.store(sum_us.load(std::memory_order_relaxed) + us, std::memory_order_relaxed);
  }
};

struct ServerStats {
  // Totals.
  std::atomic<uint64_t> ticks{0}, late_ticks{0}, skipped_ticks{0};
  // Avatars a tick thread ran from another's range (TickWorkers), which had
  // not reached them: it started later (a wake-up takes microseconds) or
  // ran slower (preempted, or a range that cost more than measured).
  std::atomic<uint64_t> tick_avatars_taken_over{0};
  // When the last tick's work ended, in µs since the start (tick thread,
  // stored with release after the counts above, so a reader that loads it
  // first with acquire sees at least that tick's counts).
  std::atomic<uint64_t> last_tick_end_us{0};
  std::atomic<uint64_t> frames_sent{0}, bytes_sent{0}, dropped_frames{0};  // I/O thread
  std::atomic<uint32_t> clients{0};                                        // I/O thread
  // UDP datagrams (PROTOCOL.md §12), I/O thread: frames and the datagrams
  // carrying them, bytes sent, datagrams received and those dropped.
  std::atomic<uint64_t> udp_frames_sent{0}, udp_datagrams_sent{0}, udp_bytes_sent{0}, udp_send_dropped{0};
  std::atomic<uint64_t> udp_datagrams_received{0}, udp_malformed{0}, udp_wrong_token{0}, udp_replayed{0};
  // NATS (PROTOCOL.md §13): the publisher's frames handed to libnats, their
  // bytes, and those dropped (its queue full, or the link down); the relay's
  // frames taken and rejected (malformed, unknown encoding); link events.
  std::atomic<uint64_t> nats_published{0}, nats_published_bytes{0}, nats_queue_full{0}, nats_disconnected_drops{0};
  std::atomic<uint64_t> nats_relayed{0}, nats_relay_rejected{0}, nats_relayed_avatars{0};
  std::atomic<uint64_t> nats_slow_consumer{0}, nats_errors{0}, nats_disconnects{0}, nats_reconnects{0};
  std::atomic<bool> nats_connected{false};
  TickHistogram tick_work;                                                 // tick thread
  // Last complete window (tick thread).
  std::atomic<double> tick_us_p50{0}, tick_us_p99{0}, tick_us_max{0}, tick_jitter_us_p99{0};
  std::atomic<double> frames_per_s{0}, bytes_per_s{0}, cpu_us_per_tick{0};
  // Level of detail (tick thread): the budget (0: off), the smoothed tick
  // cost it is compared with, and how many avatars run at update rates 1,
  // 2 and 4, published every kLodAdjustTicks.
  std::atomic<double> lod_budget_us{0}, lod_smoothed_tick_us{0};
  std::array<std::atomic<uint64_t>, 3> lod_avatars_by_rate{};
  // Since the last reset (stats request with "reset": true), for load tests:
  // published by the tick thread every few ticks.
  std::atomic<bool> reset_requested{false};
  std::atomic<uint64_t> sr_ticks{0}, sr_late{0}, sr_skipped{0};
  std::atomic<double> sr_tick_us_p50{0}, sr_tick_us_p99{0}, sr_tick_us_max{0}, sr_jitter_us_p99{0};
  // The fan-out's rounds since the reset (I/O thread, every round): from the
  // tick's notification being taken to the last write handed on, so
  // --io-threads' effect shows as time, not only as CPU.
  std::atomic<bool> fanout_reset_requested{false};
  std::atomic<double> sr_fanout_us_p50{0}, sr_fanout_us_p99{0}, sr_fanout_us_max{0};
};

}  // namespace posecast::server
