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
// An avatar that is due: its own lines this many avatars ahead, then the
// lines they point to (AvatarSim::prefetch_tick_buffers) this many, when the
// first have arrived. An update takes ~400 ns, so one avatar covers a memory
// latency; the scheduled lines they test due() on were fetched 8 ahead.
constexpr std::size_t kPrefetchStateAhead = 2;
constexpr std::size_t kPrefetchBuffersAhead = 1;

// The entries TickWork::lod_* hold.
std::size_t gather_span(const TickWork& work) {
  return std::min({work.lod_avatars.size(), work.lod_rates.size(), work.lod_auto.size()});
}

// Avatar a, its rate and lod_auto() at TickWork::lod_*[at] (< gather_span).
void gather_at(const TickWork& work, std::size_t at, AvatarSim* a) {
  work.lod_avatars[at] = a;
  work.lod_rates[at] = a->update_rate();
  work.lod_auto[at] = a->lod_auto();
}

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
  const std::size_t ids = usable_cpu_ids().size();  // none when the mask cannot be read
  return ids > 0 ? int(ids) : int(std::thread::hardware_concurrency());
}

std::vector<int> usable_cpu_ids() {
  cpu_set_t set;
  CPU_ZERO(&set);
  std::vector<int> ids;
  if (sched_getaffinity(0, sizeof set, &set) == 0) {
    for (int cpu = 0; cpu < CPU_SETSIZE; ++cpu)
      if (CPU_ISSET(cpu, &set)) ids.push_back(cpu);
  }
  return ids;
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
TickWorkers::TickWorkers(int threads, std::size_t capacity, bool pin)
    : team_(std::clamp(threads, 1, kMaxTickThreads), kTickThreadName) {
  const auto n = std::size_t(team_.size());
  // More threads than CPUs stay unpinned: two pinned to one CPU could never
  // move to another that idles (main() warns of threads_over_cpus).
  if (pin && n > 1) {
    cpus_ = usable_cpu_ids();
    if (cpus_.size() < n) cpus_.clear();
  }
  // The chunks that begin below the capacity: a whole number per range, and
  // one cut short at each range's end.
  const std::size_t timed_chunks = capacity / kClaimAvatars + n;
  for (std::size_t w = 0; w < n; ++w) {
    auto worker = std::make_unique<Worker>();
    if (n > 1) worker->timed_chunks.resize(timed_chunks);
    workers_.push_back(std::move(worker));
  }
  bounds_.resize(n + 1);
  next_bounds_.resize(n + 1);
  chunk_gathered_.resize(capacity);
  if (n > 1) costs_.resize(capacity), tick_ns_.resize(capacity);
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
  for (std::size_t w = 0; w < n; ++w) {
    Worker& worker = *workers_[w];
    worker.end = bounds_[w + 1];
    worker.next.store(bounds_[w], std::memory_order_relaxed);  // the release publishes it
  }
  work_ = work;
  auto part = [this](std::size_t w) { run_part(w); };
  team_.run(part);

  // Every worker is done: their results, and the avatars, are ours again.
  TickWorkResult result;
  for (std::size_t w = 0; w < n; ++w) result.frames += workers_[w]->frames, result.taken_over += workers_[w]->taken_over;
  // Each chunk's gather, moved down over the gaps the chunks before it left.
  const std::size_t room = gather_room(work);
  for (std::size_t w = 0; w < n && room > 0; ++w) {
    for (std::size_t begin = bounds_[w]; begin < std::min(bounds_[w + 1], room); begin += kClaimAvatars) {
      const std::size_t m = chunk_gathered_[begin];
      // Down by the gap so far (none: already in place); a forward copy to
      // a lower index never reads what it has overwritten.
      if (begin != result.gathered) {
        const auto from = std::ptrdiff_t(begin), to = std::ptrdiff_t(result.gathered);
        std::copy_n(work.lod_avatars.begin() + from, m, work.lod_avatars.begin() + to);
        std::copy_n(work.lod_rates.begin() + from, m, work.lod_rates.begin() + to);
        std::copy_n(work.lod_auto.begin() + from, m, work.lod_auto.begin() + to);
      }
      result.gathered += m;
    }
  }
  // Slots past the capacity (ids are not reused, so a long run of adds and
  // removes reaches them): here, one by one, as far as the spans reach.
  // Rates change only between ticks, so they read the same after the join.
  const std::size_t span = gather_span(work);
  for (std::size_t i = room; i < count && result.gathered < span; ++i)
    if (AvatarSim* a = work.list->by_id[i]) gather_at(work, result.gathered++, a);
  // kLodAdjustTicks ticks hold every level-of-detail phase (rates 1, 2 and 4
  // all divide it), so a window's sum is each range's full cost, whichever
  // ticks its reduced-rate avatars run on.
  if (n > 1 && work.tick % kLodAdjustTicks == 0) rebalance();
  return result;
}

std::size_t TickWorkers::gather_room(const TickWork& work) const {
  return std::min(gather_span(work), chunk_gathered_.size());
}

void TickWorkers::run_part(std::size_t self) {
  Worker& w = *workers_[self];
  const std::size_t n = workers_.size();
  const bool timed = !costs_.empty();
  const double cpu_begin = timed ? thread_cpu_ns() : 0;
  double wall_ns = 0;
  w.frames = 0;
  w.taken_over = 0;
  w.timed_chunk_count = 0;
  // Its own range first, then what the others have not claimed yet.
  for (std::size_t k = 0; k < n; ++k) {
    Worker& home = *workers_[(self + k) % n];
    for (;;) {
      const std::size_t begin = home.next.fetch_add(kClaimAvatars, std::memory_order_relaxed);
      if (begin >= home.end) break;
      const std::size_t end = std::min(begin + kClaimAvatars, home.end);
      const ChunkRun run = run_chunk(w, begin, end, home.end);
      wall_ns += run.wall_ns;
      if (k > 0) w.taken_over += run.avatars;
      if (timed && begin < costs_.size()) w.timed_chunks[w.timed_chunk_count++] = {begin, std::min(end, costs_.size())};
    }
  }
  if (!timed) return;
  // The wall times, scaled to the CPU time they took.
  const double cpu_ns = thread_cpu_ns() - cpu_begin;
  const auto scale = wall_ns > 0 ? float(cpu_ns / wall_ns) : 1.0f;
  for (std::size_t c = 0; c < w.timed_chunk_count; ++c) {
    // Its own slots only: a chunk cut short at its range's end is followed by another worker's.
    const auto [begin, end] = w.timed_chunks[c];
    for (std::size_t i = begin; i < end; ++i) costs_[i] += tick_ns_[i] * scale, tick_ns_[i] = 0;
  }
}

TickWorkers::ChunkRun TickWorkers::run_chunk(Worker& w, std::size_t begin, std::size_t end, std::size_t range_end) {
  const TickWork& work = work_;
  const std::vector<AvatarSim*>& by_id = work.list->by_id;
  const std::size_t room = gather_room(work);
  const bool gather = begin < room;
  const bool timed = !costs_.empty();
  std::size_t gathered = 0, avatars = 0;
  uint64_t frames = 0;
  Clock::time_point last = timed ? Clock::now() : Clock::time_point();
  double wall_ns = 0;
  const auto due_in_chunk = [&](std::size_t j) -> const AvatarSim* {
    const AvatarSim* b = j < end ? by_id[j] : nullptr;
    return b != nullptr && b->due(work.tick) ? b : nullptr;
  };
  // The chunk's first avatars, which no turn of the loop below fetches ahead.
  for (std::size_t j = begin; j < begin + kPrefetchStateAhead; ++j)
    if (const AvatarSim* b = due_in_chunk(j)) b->prefetch_tick_state();
  for (std::size_t i = begin; i < end; ++i) {
    AvatarSim* a = by_id[i];
    // Most avatars at a reduced rate are only looked at: fetch the state
    // that decides it a few avatars ahead, so the look costs no cache miss.
    if (i + kLodPrefetchAhead < range_end && by_id[i + kLodPrefetchAhead] != nullptr)
      __builtin_prefetch(by_id[i + kLodPrefetchAhead]->schedule_state());
    // The avatars updated next: the lines of the avatar itself, and (once
    // those are in) the lines they point to. Only in this chunk: another
    // thread may be running the next one, whose state these reads would race.
    if (const AvatarSim* b = due_in_chunk(i + kPrefetchStateAhead)) b->prefetch_tick_state();
    if (const AvatarSim* b = due_in_chunk(i + kPrefetchBuffersAhead)) b->prefetch_tick_buffers();
    if (a == nullptr) continue;
    ++avatars;
    if (gather && begin + gathered < room) gather_at(work, begin + gathered++, a);
    const bool due = timed && a->due(work.tick);
    frames += a->run_tick(work.tick, work.dt, work.period_s, w.scratch);
    if (due && i < tick_ns_.size()) {
      const Clock::time_point now = Clock::now();
      const double ns = std::chrono::duration<double, std::nano>(now - last).count();
      tick_ns_[i] = float(ns);
      wall_ns += ns;
      last = now;
    }
  }
  if (gather) chunk_gathered_[begin] = uint32_t(gathered);
  w.frames += frames;
  return {wall_ns, avatars};
}

void TickWorkers::rebalance() {
  const std::size_t count = bounds_.back();
  if (rebalance_partition(std::span<const float>(costs_).first(std::min(count, costs_.size())), count, bounds_, next_bounds_))
    bounds_.swap(next_bounds_);
  std::fill(costs_.begin(), costs_.end(), 0.0f);
}

}  // namespace posecast::server
