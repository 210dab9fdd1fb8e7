#pragma once
// TickLoop: the fixed-rate simulation on its own thread. Deadlines are
// absolute (start + k * period, steady_timer::expires_at); an overrun moves
// the deadline to the first period boundary after now and counts the
// skipped ticks instead of bursting to catch up. Each tick: apply queued
// commands (on the tick thread, before any worker runs), then advance /
// sample / model space / palette for every avatar and encode each subscribed
// stream once, spread over the tick threads (TickWorkers), publish, and wake
// the I/O thread once the last worker is done.
#include <atomic>
#include <chrono>
#include <memory>
#include <thread>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>

#include "server/avatar_list.h"
#include "server/avatar_sim.h"
#include "server/command_queue.h"
#include "server/histogram.h"
#include "server/lod_budget.h"
#include "server/server_stats.h"
#include "server/tick_notifier.h"
#include "server/tick_workers.h"

namespace posecast::server {

class TickLoop {
 public:
  using Clock = std::chrono::steady_clock;

  // tick_budget_percent: the level-of-detail budget (lod_budget.h) as a
  // percentage of the period; 0 turns the budget off (auto avatars then run
  // every tick; fixed lods still apply). tick_threads: the tick thread plus
  // workers (1 .. kMaxTickThreads, check_tick_threads); pin_tick_threads:
  // TickWorkers' pin.
  TickLoop(TickAvatars& avatars, CommandQueue& commands, TickNotifier& notifier,
           ServerStats& stats, int hz, double stats_window_s,
           double tick_budget_percent = 0, int tick_threads = 1, bool pin_tick_threads = true);
  ~TickLoop();

  void start();
  // Any thread but the tick's: the tick in progress (if any) finishes, no
  // further tick starts, and the thread is joined. Idempotent.
  void stop();
  int hz() const { return hz_; }
  int tick_threads() const { return workers_.threads(); }
  uint64_t current_tick() const { return tick_.load(std::memory_order_relaxed); }
  Clock::time_point start_time() const { return start_; }

 private:
  void schedule();
  void on_tick();
  void close_window(Clock::time_point now);
  void record_since_reset(uint64_t work_us, uint64_t jitter_us, bool late, uint64_t skipped);
  // Smooths this tick's cost and, every kLodAdjustTicks, lets LodBudgetJob
  // move rates; publishes the rate counts.
  void budget_lod(uint64_t tick, uint64_t work_us, std::size_t gathered);

  TickAvatars& avatars_;  // loaded once per tick
  CommandQueue& commands_;
  TickNotifier& notifier_;
  ServerStats& stats_;
  const int hz_;
  const Clock::duration period_;
  const uint64_t window_ticks_;
  // The avatars' work each tick, on the tick thread and the workers (each
  // with its own mixer scratch).
  TickWorkers workers_;
  // The budget's inputs, gathered during the tick (each chunk of avatars
  // by the thread that runs it, in id order after the join: tick thread
  // only), sized at start for every avatar there can be at once (the
  // scene's plus kMaxAddedAvatars): the tick never allocates for them.
  const double budget_us_;  // 0: off
  double smoothed_cost_us_ = 0;
  uint32_t decisions_below_recover_ = 0;  // in a row (kLodRecoverAfterDecisions)
  std::vector<AvatarSim*> lod_avatars_;
  std::vector<int32_t> lod_priorities_;
  std::vector<uint32_t> lod_subscribers_;
  std::vector<uint8_t> lod_auto_, lod_rates_, lod_previous_rates_;
  std::vector<uint32_t> lod_order_;
  boost::asio::io_context io_;
  boost::asio::steady_timer timer_;
  std::thread thread_;
  // Checked by the tick before it reschedules: a timer cancel alone races with
  // a wait that has already completed (its handler queued), which would then
  // reschedule and keep the loop alive forever.
  std::atomic<bool> stopping_{false};
  Clock::time_point start_;
  std::atomic<uint64_t> tick_{0};
  uint64_t last_sim_tick_ = 0;
  // Current window (tick thread only).
  Histogram work_us_, jitter_us_;
  Histogram since_reset_work_us_, since_reset_jitter_us_;  // see ServerStats::reset_requested
  uint64_t since_reset_late_ = 0, since_reset_skipped_ = 0;
  uint64_t window_start_tick_ = 0, window_frames_ = 0, window_bytes_ = 0;
  double window_cpu_us_ = 0;
  Clock::time_point window_start_;
};

}  // namespace posecast::server
