#include "server/tick_loop.h"

#include <pthread.h>
#include <time.h>

#include <cmath>

#include "server/scene_editor.h"
#include "server/thread_names.h"

namespace posecast::server {

namespace {

double process_cpu_us() {
  timespec ts{};
  clock_gettime(CLOCK_PROCESS_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e6 + double(ts.tv_nsec) / 1e3;
}

}  // namespace

TickLoop::TickLoop(TickAvatars& avatars, CommandQueue& commands, TickNotifier& notifier,
                   ServerStats& stats, int hz, double stats_window_s, double tick_budget_percent, int tick_threads,
                   bool pin_tick_threads)
    : avatars_(avatars),
      commands_(commands),
      notifier_(notifier),
      stats_(stats),
      hz_(hz),
      period_(std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(1.0 / hz))),
      window_ticks_(std::max<uint64_t>(1, uint64_t(std::llround(stats_window_s * hz)))),
      workers_(tick_threads, avatars.acquire().by_id.size() + kMaxAddedAvatars, pin_tick_threads),
      budget_us_(std::max(0.0, tick_budget_percent) / 100.0 * 1e6 / hz),
      timer_(io_) {
  const std::size_t capacity = avatars.acquire().by_id.size() + kMaxAddedAvatars;
  lod_avatars_.resize(capacity);
  lod_priorities_.resize(capacity);
  lod_subscribers_.resize(capacity);
  lod_auto_.resize(capacity);
  lod_rates_.resize(capacity);
  lod_previous_rates_.resize(capacity);
  lod_order_.resize(capacity);
  stats_.lod_budget_us.store(budget_us_, std::memory_order_relaxed);
}

TickLoop::~TickLoop() { stop(); }

void TickLoop::start() {
  start_ = Clock::now();
  window_start_ = start_;
  window_cpu_us_ = process_cpu_us();
  timer_.expires_at(start_ + period_);
  schedule();
  workers_.start();
  thread_ = std::thread([this] {
    ::pthread_setname_np(::pthread_self(), kTickThreadName);
    workers_.pin_caller();
    io_.run();
  });
}

void TickLoop::stop() {
  if (!thread_.joinable()) return;
  stopping_.store(true, std::memory_order_release);
  // Wakes a thread waiting on the timer; a tick already running sees the flag.
  io_.stop();
  thread_.join();
  workers_.stop();  // after the tick thread: no tick is in progress
}

void TickLoop::schedule() {
  if (stopping_.load(std::memory_order_acquire)) return;
  timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec && !stopping_.load(std::memory_order_acquire)) on_tick();
  });
}

void TickLoop::on_tick() {
  const Clock::time_point deadline = timer_.expiry();
  const Clock::time_point begin = Clock::now();
  const uint64_t tick = uint64_t((deadline - start_) / period_);
  tick_.store(tick, std::memory_order_relaxed);

  // One list for the whole tick: the I/O thread may publish another meanwhile.
  const AvatarList& list = avatars_.acquire();
  // A command for an avatar removed or reloaded since it was queued is dropped:
  // its clip pointers belong to the avatar it was built for.
  while (auto c = commands_.pop())
    if (c->avatar < list.by_id.size() && list.by_id[c->avatar] == c->target) list.by_id[c->avatar]->apply(*c);
  // Time follows the tick number, so a skipped tick still moves the clips on.
  const double dt = double(tick - last_sim_tick_) * std::chrono::duration<double>(period_).count();
  last_sim_tick_ = tick;
  const double period_s = std::chrono::duration<double>(period_).count();
  // The budget decides every kLodAdjustTicks ticks, on this tick's avatars:
  // only then are they gathered for it.
  const bool deciding = tick % kLodAdjustTicks == 0;
  const TickWorkResult done = workers_.run({.list = &list, .tick = tick, .dt = dt, .period_s = period_s,
                                            .lod_avatars = deciding ? std::span(lod_avatars_) : std::span<AvatarSim*>(),
                                            .lod_rates = lod_rates_, .lod_auto = lod_auto_});
  const uint64_t frames = done.frames;
  if (done.taken_over) stats_.tick_avatars_taken_over.fetch_add(done.taken_over, std::memory_order_relaxed);
  const std::size_t gathered = done.gathered;
  // Rates change only between ticks' loops, so this tick's frames carry the
  // rate they were scheduled with.
  avatars_.done(list);
  if (frames) notifier_.notify();

  const Clock::time_point end = Clock::now();
  const auto work_us = uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(end - begin).count());
  const auto jitter_us = uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(begin - deadline).count());
  work_us_.add(work_us);
  jitter_us_.add(jitter_us);
  stats_.tick_work.add(work_us);
  stats_.ticks.fetch_add(1, std::memory_order_relaxed);
  Clock::time_point next = deadline + period_;
  // CONVENTIONS.md 10: work ended after the next deadline; `end` is after
  // run() joined the workers, so it is the last worker's end.
  const bool late = end > next;
  if (late) stats_.late_ticks.fetch_add(1, std::memory_order_relaxed);
  uint64_t behind = 0;
  if (next <= end) {
    // Skip to the first period boundary after now; never burst.
    behind = uint64_t((end - next) / period_) + 1;
    next += behind * period_;
    stats_.skipped_ticks.fetch_add(behind, std::memory_order_relaxed);
  }
  stats_.last_tick_end_us.store(uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(end - start_).count()),
                                 std::memory_order_release);
  record_since_reset(work_us, jitter_us, late, behind);
  budget_lod(tick, work_us, gathered);
  if (tick + 1 - window_start_tick_ >= window_ticks_) close_window(end);
  timer_.expires_at(next);
  schedule();
}

void TickLoop::record_since_reset(uint64_t work_us, uint64_t jitter_us, bool late, uint64_t skipped) {
  if (stats_.reset_requested.exchange(false, std::memory_order_relaxed)) {
    since_reset_work_us_.clear();
    since_reset_jitter_us_.clear();
    since_reset_late_ = since_reset_skipped_ = 0;
    return;  // this tick belongs to before the reset
  }
  since_reset_work_us_.add(work_us);
  since_reset_jitter_us_.add(jitter_us);
  since_reset_late_ += late;
  since_reset_skipped_ += skipped;
  if (since_reset_work_us_.total() % 8 != 1) return;  // a scan of ~400 buckets, every 8 ticks
  stats_.sr_ticks.store(since_reset_work_us_.total(), std::memory_order_relaxed);
  stats_.sr_late.store(since_reset_late_, std::memory_order_relaxed);
  stats_.sr_skipped.store(since_reset_skipped_, std::memory_order_relaxed);
  stats_.sr_tick_us_p50.store(double(since_reset_work_us_.percentile(0.5)), std::memory_order_relaxed);
  stats_.sr_tick_us_p99.store(double(since_reset_work_us_.percentile(0.99)), std::memory_order_relaxed);
  stats_.sr_tick_us_max.store(double(since_reset_work_us_.max()), std::memory_order_relaxed);
  stats_.sr_jitter_us_p99.store(double(since_reset_jitter_us_.percentile(0.99)), std::memory_order_relaxed);
}

void TickLoop::budget_lod(uint64_t tick, uint64_t work_us, std::size_t gathered) {
  smoothed_cost_us_ += kLodCostSmoothing * (double(work_us) - smoothed_cost_us_);
  stats_.lod_smoothed_tick_us.store(smoothed_cost_us_, std::memory_order_relaxed);
  if (tick % kLodAdjustTicks != 0) return;
  // The avatar list cannot change before the next tick, so these pointers
  // are the ones this tick played. Priorities and subscriber counts (one
  // cache miss each per avatar) are read only when the job will act, and
  // only avatars whose rate changed are written.
  if (budget_us_ > 0) {
    const bool below = smoothed_cost_us_ < budget_us_ * kLodRecoverBelow;
    decisions_below_recover_ = below ? decisions_below_recover_ + 1 : 0;
    const LodBudgetJob job{.cost_us = smoothed_cost_us_, .budget_us = budget_us_,
                           .may_recover = decisions_below_recover_ >= kLodRecoverAfterDecisions,
                           .priorities = std::span(lod_priorities_).first(gathered),
                           .subscribers = std::span(lod_subscribers_).first(gathered),
                           .auto_lod = std::span(lod_auto_).first(gathered),
                           .rates = std::span(lod_rates_).first(gathered), .order = lod_order_};
    if (job.acts()) {
      for (std::size_t i = 0; i < gathered; ++i) {
        lod_priorities_[i] = lod_avatars_[i]->priority();
        lod_subscribers_[i] = lod_avatars_[i]->subscriber_count();
        lod_previous_rates_[i] = lod_rates_[i];
      }
      if (job.Run() > 0)
        for (std::size_t i = 0; i < gathered; ++i)
          if (lod_rates_[i] != lod_previous_rates_[i]) lod_avatars_[i]->set_update_rate(lod_rates_[i]);
    }
  }
  // lod_rates_ now holds every avatar's rate from the next tick on (fixed
  // ones as gathered, auto ones as the job left them).
  std::array<uint64_t, 3> by_rate{};  // rates 1, 2, 4
  for (std::size_t i = 0; i < gathered; ++i) {
    const uint8_t r = lod_rates_[i];
    ++by_rate[r >= 4 ? 2 : r >= 2 ? 1 : 0];
  }
  for (std::size_t k = 0; k < by_rate.size(); ++k) stats_.lod_avatars_by_rate[k].store(by_rate[k], std::memory_order_relaxed);
}

void TickLoop::close_window(Clock::time_point now) {
  const double seconds = std::chrono::duration<double>(now - window_start_).count();
  const uint64_t frames = stats_.frames_sent.load(std::memory_order_relaxed);
  const uint64_t bytes = stats_.bytes_sent.load(std::memory_order_relaxed);
  const double cpu = process_cpu_us();
  const uint64_t ticks = std::max<uint64_t>(work_us_.total(), 1);
  stats_.tick_us_p50.store(double(work_us_.percentile(0.5)), std::memory_order_relaxed);
  stats_.tick_us_p99.store(double(work_us_.percentile(0.99)), std::memory_order_relaxed);
  stats_.tick_us_max.store(double(work_us_.max()), std::memory_order_relaxed);
  stats_.tick_jitter_us_p99.store(double(jitter_us_.percentile(0.99)), std::memory_order_relaxed);
  if (seconds > 0) {
    stats_.frames_per_s.store(double(frames - window_frames_) / seconds, std::memory_order_relaxed);
    stats_.bytes_per_s.store(double(bytes - window_bytes_) / seconds, std::memory_order_relaxed);
  }
  stats_.cpu_us_per_tick.store((cpu - window_cpu_us_) / double(ticks), std::memory_order_relaxed);
  work_us_.clear();
  jitter_us_.clear();
  window_frames_ = frames;
  window_bytes_ = bytes;
  window_cpu_us_ = cpu;
  window_start_ = now;
  window_start_tick_ = tick_.load(std::memory_order_relaxed) + 1;
}

}  // namespace posecast::server
