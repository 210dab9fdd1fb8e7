#pragma once
// TickWorkers: one tick's avatars spread over a fixed pool of threads
// (issue 14 item 1, --tick-threads), a ThreadTeam: worker 0 is the calling
// thread (the tick's own); workers 1 .. N-1 are the team's threads. run()
// releases them, runs worker 0's part, and returns once the last worker is
// done: no lock, no allocation, no logging.
//
// Each worker has a home range of AvatarList::by_id, contiguous, and a
// TickScratch of its own. It claims its range kClaimAvatars avatars at a
// time from the range's cursor (one relaxed fetch_add), and once its own
// range is empty it claims from the others' the same way (worker w + 1's
// first, then w + 2's, ...). The rest of the range of a worker that wakes
// late or is preempted is therefore run by the others meanwhile; the tick
// still ends at the join, so it waits for that worker's lateness and its
// chunk in hand, not for its range. The fetch_add gives every chunk to exactly one
// worker, so an avatar's state, streams and history are written by one
// thread per tick and need no lock; run() returning happens-after every
// worker's writes. Home ranges rather than one shared cursor: when nothing
// is late, an avatar stays in one core's cache from tick to tick.
//
// The home ranges follow measured cost: a worker times every avatar it
// updates (one clock read per update and one per chunk; the ~10 ns look at
// an avatar that is not due is charged to the next one), and these wall
// times, which preemption inflates, are scaled at the end of its part to
// the thread CPU time the part took (two reads per worker per tick), so
// that what a range adds up to is what its avatars cost. They are summed per
// avatar over kLodAdjustTicks ticks, which hold every level-of-detail
// phase; on the decision ticks the boundaries move to where the costs split
// evenly (rebalance_partition). Avatars added since the last move belong to
// the last worker until the next one.
#include <atomic>
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <string>
#include <utility>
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
// Avatars per claim: a demo avatar updates in about a microsecond, so a
// worker holds ~16 us of work that nobody else can take, and a claim
// (a fetch_add on a line another worker may hold) is under 1 % of a chunk.
inline constexpr std::size_t kClaimAvatars = 16;

// The CPUs this process may run on: its affinity mask, so taskset and
// cpusets count. Their number, and their ids in ascending order.
int usable_cpus();
std::vector<int> usable_cpu_ids();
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
  std::size_t taken_over = 0; // avatars run by a worker other than their home range's (it had not reached them)
};

class TickWorkers {
 public:
  using Clock = std::chrono::steady_clock;

  // threads: 1 .. kMaxTickThreads (check_tick_threads); 1 runs everything
  // on the caller, as the tick did before there were workers. capacity:
  // the avatars the level-of-detail gather and the cost estimates hold (the
  // scene's plus kMaxAddedAvatars); avatars in later slots are gathered
  // after the join and costed at the mean. pin: with more than one thread
  // and no more than the usable CPUs, tick thread k runs only on the k-th
  // usable CPU, the caller once it calls pin_caller(). Unpinned, Linux puts a worker
  // woken by the tick thread on the tick thread's CPU (its wake-affine
  // placement), where it waits for the tick thread's timeslice while
  // another CPU idles: on a 2-vCPU VM two unpinned threads ran the tick
  // slower than one (BENCHMARKS.md "Tick threads pinned").
  TickWorkers(int threads, std::size_t capacity, bool pin = true);
  TickWorkers(const TickWorkers&) = delete;
  TickWorkers& operator=(const TickWorkers&) = delete;

  // Creates and names the threads (posecast-tick1, ...). Once.
  void start() { team_.start(cpus_); }
  // On the thread that will call run(), before it does.
  void pin_caller() const {
    if (!cpus_.empty()) pin_this_thread(cpus_.front());
  }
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
    // This tick's, written by the worker itself.
    uint64_t frames = 0;
    std::size_t taken_over = 0;
    // The chunks it ran this tick whose avatars it timed: [begin, end) within the capacity.
    std::vector<std::pair<std::size_t, std::size_t>> timed_chunks;
    std::size_t timed_chunk_count = 0;
    // This tick's home range [bounds_[w], end): its next unclaimed avatar,
    // which every worker claims from, and its end, both set by run() before
    // the release, on a line of their own, apart from what the worker writes
    // per chunk.
    alignas(64) std::atomic<std::size_t> next{0};
    std::size_t end = 0;
  };
  void run_part(std::size_t self);
  // Runs by_id[begin, end), part of a range that ends at range_end, on
  // worker w: the wall time it timed and the avatars (non-null slots) it ran.
  struct ChunkRun {
    double wall_ns = 0;
    std::size_t avatars = 0;
  };
  ChunkRun run_chunk(Worker& w, std::size_t begin, std::size_t end, std::size_t range_end);
  // The slots a gather may fill: TickWork::lod_*'s and chunk_gathered_'s sizes.
  std::size_t gather_room(const TickWork& work) const;
  void rebalance();

  std::vector<std::unique_ptr<Worker>> workers_;
  // Range boundaries over by_id (size threads + 1), and the scratch a
  // rebalance writes; the last entry is the list's size when last used.
  std::vector<std::size_t> bounds_, next_bounds_;
  // Nanoseconds per avatar slot (capacity entries): since the last
  // rebalance, and this tick's wall times before the worker scales them.
  // An avatar's entries are written by the worker that ran it.
  std::vector<float> costs_, tick_ns_;
  // This tick's level-of-detail gather: the chunk that begins at slot s
  // writes its avatars at TickWork::lod_*[s ..] and their count here at [s];
  // after the join, run() closes the gaps, in id order.
  std::vector<uint32_t> chunk_gathered_;
  std::vector<int> cpus_;     // tick thread k's is cpus_[k]; empty: unpinned
  bool partitioned_ = false;  // bounds_ set from a list yet
  TickWork work_;             // this tick's, read by the workers after the release
  ThreadTeam team_;           // last: its threads stop before the workers' state goes
};

}  // namespace posecast::server
