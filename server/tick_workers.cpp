#include "server/tick_workers.h"

#include <sched.h>
#include <time.h>

#include <algorithm>
#include <cassert>
#include <thread>

#include <fmt/format.h>

#include "server/lod_budget.h"
#include "server/thread_names.h"

namespace posecast::server {

namespace {

// Avatars ahead whose schedule is prefetched: enough to cover a memory
// latency (~100 ns) at the ~10 ns a skipped avatar takes.
constexpr std::size_t kLodPrefetchAhead = 8;

double thread_cpu_ns() {
  timespec ts{};
  clock_gettime(CLOCK_THREAD_CPUTIME_ID, &ts);
  return double(ts.tv_sec) * 1e9 + double(ts.tv_nsec);
}

}  // namespace

tl::expected<int, std::string> check_tick_threads(int threads) {
  if (threads < 1 || threads > kMaxTickThreads)
    return tl::unexpected(fmt::format("{} is out of 1..{} (the tick thread plus its workers)", threads, kMaxTickThreads));
  return threads;
}

int usable_cpus() {
  cpu_set_t set;
  CPU_ZERO(&set);
  return sched_getaffinity(0, sizeof set, &set) == 0 ? CPU_COUNT(&set) : int(std::thread::hardware_concurrency());
}

int default_tick_threads(int io_threads) { return std::clamp(usable_cpus() - io_threads, 1, kMaxTickThreads); }

bool rebalance_partition(std::span<const float> costs, std::size_t items, std::span<const std::size_t> bounds,
                         std::span<std::size_t> next) {
  const std::size_t n = bounds.size() - 1;
  assert(n >= 1 && next.size() == n + 1);
  const std::size_t measured = std::min(costs.size(), items);
  double known = 0;
  for (std::size_t i = 0; i < measured; ++i) known += costs[i];
  const double fill = measured > 0 ? known / double(measured) : 1.0;
  const auto cost_of = [&](std::size_t i) { return i < measured ? double(costs[i]) : fill; };
  const double total = known + fill * double(items - measured);
  // One pass: each boundary at the item boundary nearest its share of the total.
  next[0] = 0;
  std::size_t i = 0;
  double before = 0;  // cost of items [0, i)
  for (std::size_t k = 1; k < n; ++k) {
    const double target = total * double(k) / double(n);
    while (i < items && before + cost_of(i) <= target) before += cost_of(i++);
    // Item i straddles the target: it goes to the side that leaves the nearer sum.
    const bool take = i < items && before + cost_of(i) - target < target - before;
    next[k] = i + (take ? 1 : 0);
    if (take) before += cost_of(i++);
  }
  next[n] = items;
  // Whole items may not split evenly (one costly avatar): keep the old
  // boundaries unless the new ones are clearly better, which also keeps two
  // nearly equal partitions from taking turns.
  const auto worst = [&](const auto& b) {
    double w = 0;
    for (std::size_t k = 0; k < n; ++k) {
      double c = 0;
      for (std::size_t j = std::min(b[k], items); j < std::min(b[k + 1], items); ++j) c += cost_of(j);
      w = std::max(w, c);
    }
    return w;
  };
  if (total > 0 && worst(next) <= worst(bounds) * (1 - kRebalanceMinGain)) return true;
  for (std::size_t k = 0; k <= n; ++k) next[k] = std::min(bounds[k], items);
  next[n] = items;
  return false;
}

// Out of range only through an embedding's ServerOptions, which
// ServerApp::listen() refuses before any tick runs.
TickWorkers::TickWorkers(int threads, std::size_t capacity)
    : team_(std::clamp(threads, 1, kMaxTickThreads), kTickThreadName) {
  const auto n = std::size_t(team_.size());
  for (std::size_t w = 0; w < n; ++w) {
    auto worker = std::make_unique<Worker>();
    worker->lod_avatars.resize(capacity);
    worker->lod_rates.resize(capacity);
    worker->lod_auto.resize(capacity);
    workers_.push_back(std::move(worker));
  }
  bounds_.resize(n + 1);
  next_bounds_.resize(n + 1);
  if (n > 1) costs_.resize(capacity);
}

TickWorkResult TickWorkers::run(const TickWork& work) {
  const std::size_t count = work.list->by_id.size();
  const std::size_t n = workers_.size();
  if (!partitioned_) {
    // No measurement yet: equal counts.
    for (std::size_t k = 0; k <= n; ++k) bounds_[k] = count * k / n;
    partitioned_ = true;
  }
  // A list that grew since the last rebalance: the new avatars (the highest
  // ids) go to the last worker; one that lost its tail shortens the ranges.
  bounds_[n] = count;
  for (std::size_t k = n; k-- > 0;) bounds_[k] = std::min(bounds_[k], bounds_[k + 1]);
  for (std::size_t w = 0; w < n; ++w) workers_[w]->begin = bounds_[w], workers_[w]->end = bounds_[w + 1];
  work_ = work;
  auto part = [this](std::size_t w) { run_part(*workers_[w]); };
  team_.run(part);

  // Every worker is done: their results, and the avatars, are ours again.
  // Their gathers, in worker order, are the list's avatars in id order.
  TickWorkResult result;
  for (std::size_t w = 0; w < n; ++w) {
    const Worker& worker = *workers_[w];
    result.frames += worker.frames;
    const std::size_t m = std::min(worker.gathered, work.lod_avatars.size() - result.gathered);
    std::copy_n(worker.lod_avatars.begin(), m, work.lod_avatars.begin() + std::ptrdiff_t(result.gathered));
    std::copy_n(worker.lod_rates.begin(), m, work.lod_rates.begin() + std::ptrdiff_t(result.gathered));
    std::copy_n(worker.lod_auto.begin(), m, work.lod_auto.begin() + std::ptrdiff_t(result.gathered));
    result.gathered += m;
  }
  // kLodAdjustTicks ticks hold every level-of-detail phase (rates 1, 2 and 4
  // all divide it), so a window's sum is each range's full cost, whichever
  // ticks its reduced-rate avatars run on.
  if (n > 1 && work.tick % kLodAdjustTicks == 0) rebalance();
  return result;
}

void TickWorkers::run_part(Worker& w) {
  const TickWork& work = work_;
  const std::vector<AvatarSim*>& by_id = work.list->by_id;
  const std::size_t end = w.end;
  const bool gather = !work.lod_avatars.empty();
  const std::size_t room = w.lod_avatars.size();
  const bool timed = !costs_.empty();
  std::size_t gathered = 0;
  uint64_t frames = 0;
  const double cpu_begin = timed ? thread_cpu_ns() : 0;
  Clock::time_point last = timed ? Clock::now() : Clock::time_point();
  double wall_ns = 0;
  for (std::size_t i = w.begin; i < end; ++i) {
    AvatarSim* a = by_id[i];
    // Most avatars at a reduced rate are only looked at: fetch the state
    // that decides it a few avatars ahead, so the look costs no cache miss.
    if (i + kLodPrefetchAhead < end && by_id[i + kLodPrefetchAhead] != nullptr)
      __builtin_prefetch(by_id[i + kLodPrefetchAhead]->schedule_state());
    if (a == nullptr) continue;
    if (gather && gathered < room) {
      w.lod_avatars[gathered] = a;
      w.lod_rates[gathered] = a->update_rate();
      w.lod_auto[gathered] = a->lod_auto();
      ++gathered;
    }
    const bool due = timed && a->due(work.tick);
    frames += a->run_tick(work.tick, work.dt, work.period_s, w.scratch);
    if (due && i < costs_.size()) {
      const Clock::time_point now = Clock::now();
      const double ns = std::chrono::duration<double, std::nano>(now - last).count();
      costs_[i] += float(ns);
      wall_ns += ns;
      last = now;
    }
  }
  w.frames = frames;
  w.gathered = gathered;
  if (timed) {
    w.window_cpu_ns += thread_cpu_ns() - cpu_begin;
    w.window_wall_ns += wall_ns;
  }
}

void TickWorkers::rebalance() {
  const std::size_t count = bounds_.back();
  // The ranges have not moved since the window began (only the last one
  // grows with the list), so each worker's times are the ones in its range.
  for (std::size_t w = 0; w < workers_.size(); ++w) {
    Worker& worker = *workers_[w];
    if (worker.window_wall_ns > 0) {
      const auto scale = float(worker.window_cpu_ns / worker.window_wall_ns);
      for (std::size_t i = bounds_[w]; i < std::min(bounds_[w + 1], costs_.size()); ++i) costs_[i] *= scale;
    }
    worker.window_cpu_ns = worker.window_wall_ns = 0;
  }
  if (rebalance_partition(std::span<const float>(costs_).first(std::min(count, costs_.size())), count, bounds_, next_bounds_))
    bounds_.swap(next_bounds_);
  std::fill(costs_.begin(), costs_.end(), 0.0f);
}

}  // namespace posecast::server
