#pragma once
// TickWorkers: one tick's avatars spread over a fixed pool of threads
// (issue 14 item 1, --tick-threads), a ThreadTeam: worker 0 is the calling
// thread (the tick's own); workers 1 .. N-1 are the team's threads. run()
// releases them, runs worker 0's part, and returns once the last worker is
// done: no lock, no allocation, no logging.
//
// Each worker runs AvatarSim::run_tick over one contiguous range of
// AvatarList::by_id with a TickScratch of its own. An avatar is on exactly
// one range per tick and the ranges move only between ticks, so an avatar's
// state, streams and history are written by one thread at a time and need
// no lock; run() returning happens-after every worker's writes.
// Contiguous ranges rather than work stealing or an interleave: an avatar
// stays in one core's cache from tick to tick, the workers' gathers
// concatenate into id order, and a tick costs one release and one join.
//
// The ranges follow measured cost: each worker times every avatar it
// updates (one clock read per update; the ~10 ns look at an avatar that is
// not due is charged to the next one) and sums the times per avatar over
// kLodAdjustTicks ticks, which hold every level-of-detail phase. Those are
// wall times, which a preempted worker inflates: each range's are scaled to
// the thread CPU time its worker spent on it (two reads per worker per
// tick), so the ranges' totals are what their avatars cost and the
// per-avatar times only say how it is spread. On the decision ticks the
// boundaries move to where the costs split evenly (rebalance_partition). Avatars added since the last move run on
// the last worker until the next one.
#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/mixer.h"
#include "server/avatar_list.h"
#include "server/thread_team.h"

namespace posecast::server {

// --tick-threads: worker 0 plus at most 63 threads, so that every worker's
// name fits pthread's 15 characters (posecast-tick63) and the workers'
// scratch (one TickScratch each, sized for kMaxNodes) stays bounded.
inline constexpr int kMaxTickThreads = 64;
// A rebalance moves the boundaries only when the model predicts that the
// costliest worker gets at least this much cheaper: measurements on a shared
// machine wobble by a few percent, and each move migrates avatars' state to
// another core's cache.
inline constexpr double kRebalanceMinGain = 0.05;

// The CPUs this process may run on: its affinity mask, so taskset and
// cpusets count.
int usable_cpus();
// Checks a --tick-threads value: 1 .. kMaxTickThreads.
tl::expected<int, std::string> check_tick_threads(int threads);
// The binary's default: usable_cpus() less the I/O threads (--io-threads),
// at least 1, at most kMaxTickThreads.
int default_tick_threads(int io_threads = 1);

// Splits `items` items into n = bounds.size() - 1 contiguous ranges of
// about equal cost. costs[i] is item i's measured cost; items at and past
// costs.size() are taken at the mean of the measured ones. Each new
// boundary k is the item boundary where the cumulative cost comes nearest
// to k / n of the total, so no range costs more than total / n plus one
// item. Writes `next` (next[0] == 0, next[n] == items) and returns true when
// that makes the costliest range cheaper by at least kRebalanceMinGain;
// otherwise `next` = `bounds` (each end clamped to items), false.
bool rebalance_partition(std::span<const float> costs, std::size_t items, std::span<const std::size_t> bounds,
                         std::span<std::size_t> next);

// The inputs of one tick, the same for every worker.
struct TickWork {
  const AvatarList* list = nullptr;
  uint64_t tick = 0;
  double dt = 0, period_s = 0;  // AvatarSim::run_tick's
  // On the ticks the level-of-detail budget decides: filled with the list's
  // avatars (nullptr slots skipped) in id order, their rates and lod_auto(),
  // as many as fit. Empty: nothing is gathered.
  std::span<AvatarSim*> lod_avatars;
  std::span<uint8_t> lod_rates, lod_auto;
};

struct TickWorkResult {
  uint64_t frames = 0;        // the frames run_tick encoded, summed over the workers
  std::size_t gathered = 0;   // entries of TickWork::lod_* filled
};

class TickWorkers {
 public:
  using Clock = std::chrono::steady_clock;

  // threads: 1 .. kMaxTickThreads (check_tick_threads); 1 runs everything
  // on the caller, as the tick did before there were workers. capacity:
  // the avatars the level-of-detail gather and the cost estimates hold (the
  // scene's plus kMaxAddedAvatars); later slots are gathered as far as
  // room remains and costed at the mean.
  TickWorkers(int threads, std::size_t capacity);
  TickWorkers(const TickWorkers&) = delete;
  TickWorkers& operator=(const TickWorkers&) = delete;

  // Creates and names the threads (posecast-tick1, ...). Once.
  void start() { team_.start(); }
  // Not during run(): the threads exit and are joined. Idempotent.
  void stop() { team_.stop(); }
  int threads() const { return int(workers_.size()); }

  // The thread that called start() (or any one thread, when threads() is 1):
  // one tick over work.list; returns after every worker has finished.
  TickWorkResult run(const TickWork& work);
  // Where worker w's range begins, for tests: bounds()[w] .. bounds()[w + 1].
  std::span<const std::size_t> bounds() const { return bounds_; }

 private:
  // One per worker, each on its own cache lines: the fields a worker
  // writes every tick would otherwise bounce between cores.
  struct alignas(64) Worker {
    TickScratch scratch;
    std::size_t begin = 0, end = 0;  // this tick's range (set by run() before the release)
    uint64_t frames = 0;             // this tick's
    // This tick's level-of-detail gather over the range, copied out in
    // worker order (= id order) after the join.
    std::size_t gathered = 0;
    std::vector<AvatarSim*> lod_avatars;
    std::vector<uint8_t> lod_rates, lod_auto;
    // Since the last rebalance: the thread's CPU time in its ranges, and the
    // wall times it added to costs_.
    double window_cpu_ns = 0, window_wall_ns = 0;
  };
  void run_part(Worker& w);
  void rebalance();

  std::vector<std::unique_ptr<Worker>> workers_;
  // Range boundaries over by_id (size threads + 1), and the scratch a
  // rebalance writes; the last entry is the list's size when last used.
  std::vector<std::size_t> bounds_, next_bounds_;
  // Nanoseconds per avatar slot since the last rebalance (capacity
  // entries): each worker writes only its range's.
  std::vector<float> costs_;
  bool partitioned_ = false;  // bounds_ set from a list yet
  TickWork work_;             // this tick's, read by the workers after the release
  ThreadTeam team_;           // last: its threads stop before the workers' state goes
};

}  // namespace posecast::server
