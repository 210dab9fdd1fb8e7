// The tick spread over worker threads (issue 14 item 1, TickWorkers). The
// references are independent of the pool: the frames come from a plain loop
// over AvatarSim::run_tick with one scratch (what the tick did before it had
// workers), the level-of-detail gather from reading the list here, the
// partition from a brute-force search over every split, and late ticks from
// a work time this test measures with its own clock. Last, the whole server
// with workers, on 127.0.0.1 port 0, against the sequence rule and the
// server's own count of dropped frames.
#include <sched.h>

#include <algorithm>
#include <array>
#include <chrono>
#include <filesystem>
#include <fstream>
#include <map>
#include <memory>
#include <random>
#include <thread>
#include <tuple>
#include <vector>

#include <gtest/gtest.h>

#include "client/connection.h"
#include "proto/pose_frame.h"
#include "server/avatar_list.h"
#include "server/server_app.h"
#include "server/tick_loop.h"
#include "server/thread_names.h"
#include "server/tick_workers.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace posecast::server;
using namespace std::chrono_literals;

namespace {

constexpr double kPeriodS = 1.0 / 30;
constexpr std::array kKinds{StreamKind::kTrsQ, StreamKind::kMat43Palette, StreamKind::kMat43Model};

// Random rigs of different joint counts (one clip each) interleaved with
// demo avatars (several clips, so they can blend): rig, demo, rig, demo, ...
// Costs differ from avatar to avatar.
std::vector<LoadedAvatar> mixed_scene(int demo, std::vector<int> rig_joints) {
  std::vector<AvatarSpec> specs = demo_scene(demo);
  for (std::size_t i = 0; i < rig_joints.size(); ++i) {
    AvatarSpec s;
    s.name = "rig-" + std::to_string(i);
    s.file = "builtin:random";
    s.joints = rig_joints[i];
    s.seed = 10 + i;
    specs.insert(specs.begin() + std::ptrdiff_t(std::min(specs.size(), 2 * i)), s);
  }
  auto loaded = load_scene(specs);
  EXPECT_TRUE(loaded) << (loaded ? "" : loaded.error().message);
  return loaded ? *loaded : std::vector<LoadedAvatar>{};
}

// Each with the streams `kinds` subscribed.
struct Avatars {
  std::vector<std::unique_ptr<AvatarSim>> owned;
  AvatarList list;
  explicit Avatars(const std::vector<LoadedAvatar>& scene, std::span<const StreamKind> kinds = kKinds) {
    for (std::size_t i = 0; i < scene.size(); ++i) {
      owned.push_back(std::make_unique<AvatarSim>(uint32_t(i), scene[i]));
      for (StreamKind k : kinds) {
        owned.back()->enable_stream(k).subscribers = 1;
      }
      list.by_id.push_back(owned.back().get());
    }
  }
};

// (avatar, kind, tick) -> the encoded frame.
using Frames = std::map<std::tuple<uint32_t, int, uint64_t>, std::vector<std::byte>>;

void take_frames(AvatarList& list, uint64_t tick, Frames& out) {
  for (AvatarSim* a : list.by_id) {
    if (a == nullptr) continue;
    for (StreamKind k : kKinds)
      if (const PoseStream::Slot* s = a->stream(k).take_latest())
        out[{a->id(), int(k), tick}] = std::vector<std::byte>(s->bytes.get(), s->bytes.get() + s->size);
  }
}

// What the tick's own loop does at these ticks, besides run_tick: the commands
// (crossfades and masked layers, so the mixer scratch is used; applied
// before the avatars run, as the tick does) and reduced update rates.
void before_tick(AvatarList& list, uint64_t tick) {
  for (AvatarSim* a : list.by_id) {
    if (a == nullptr) continue;
    if (tick == 1 && a->id() % 3 == 1) a->set_update_rate(a->id() % 2 ? 2 : 4);
    if (tick == 4 && a->clip_count() > 1) {
      AvatarCommand c{.avatar = a->id(), .target = a, .set_layers = true, .layer_count = 1};
      c.layers[0] = {.clip = a->clip(1), .clip_index = 1};
      c.fade = 20 * kPeriodS;  // still blending at the end
      if (const int mask = a->find_mask("upper_body"); mask >= 0 && a->id() % 2 == 0) {
        c.layer_count = 2;
        c.layers[1] = {.clip = a->clip(0), .clip_index = 0, .weight = 0.7f, .mask = int16_t(mask)};
      }
      a->apply(c);
    }
  }
}

TickWork no_gather(const AvatarList& list, uint64_t tick) {
  return {.list = &list, .tick = tick, .dt = kPeriodS, .period_s = kPeriodS, .lod_avatars = {}, .lod_rates = {}, .lod_auto = {}};
}

// Four rebalances: on a loaded machine one window's measured costs can come
// out even by chance (first-touch page faults on the cheap range's thread,
// preemption), and then that rebalance rightly keeps the boundaries.
constexpr uint64_t kTicks = 4 * kLodAdjustTicks + 3;

Frames reference_frames(const std::vector<LoadedAvatar>& scene, bool with_hole) {
  Avatars avatars(scene);
  if (with_hole) avatars.list.by_id[3] = nullptr;  // a removed avatar
  TickScratch scratch;
  Frames frames;
  for (uint64_t tick = 1; tick <= kTicks; ++tick) {
    before_tick(avatars.list, tick);
    for (AvatarSim* a : avatars.list.by_id)
      if (a != nullptr) a->run_tick(tick, kPeriodS, kPeriodS, scratch);
    take_frames(avatars.list, tick, frames);
  }
  return frames;
}

}  // namespace

// The same scene with 1, 2 and 3 tick threads (and 2 with a removed
// avatar's slot) gives the frames a single loop gives, byte for byte, tick
// by tick, across rebalances, blends and reduced rates; each decision tick
// gathers every avatar in id order.
TEST(TickWorkers, FramesAreBitForBitThoseOfOneLoop) {
  // The costly rigs in the first half: the equal-count start is
  // unbalanced, so the boundaries move during the run. Every range holds
  // demo avatars, which blend: the workers use their scratch at once.
  const std::vector<LoadedAvatar> scene = mixed_scene(6, {160, 120, 100, 4, 3, 2});
  for (bool with_hole : {false, true}) {
    const Frames expected = reference_frames(scene, with_hole);
    ASSERT_FALSE(expected.empty());
    for (int threads : {1, 2, 3}) {
      if (with_hole && threads != 2) continue;  // the hole changes the ranges, not how the threads meet: one count suffices
      SCOPED_TRACE(::testing::Message() << threads << " threads, hole " << with_hole);
      Avatars avatars(scene);
      if (with_hole) avatars.list.by_id[3] = nullptr;
      TickWorkers workers(threads, avatars.list.by_id.size());
      workers.start();
      std::vector<std::vector<std::size_t>> bounds_seen;
      std::vector<AvatarSim*> lod_avatars(avatars.list.by_id.size());
      std::vector<uint8_t> lod_rates(lod_avatars.size()), lod_auto(lod_avatars.size());
      Frames frames;
      uint64_t frame_count = 0;
      for (uint64_t tick = 1; tick <= kTicks; ++tick) {
        before_tick(avatars.list, tick);
        const bool deciding = tick % kLodAdjustTicks == 0;
        // The reference gather, read before the tick (run_tick changes no rate).
        std::vector<std::pair<AvatarSim*, uint8_t>> want;
        for (AvatarSim* a : avatars.list.by_id)
          if (a != nullptr) want.emplace_back(a, a->update_rate());
        std::fill(lod_avatars.begin(), lod_avatars.end(), nullptr);
        const TickWorkResult r =
            workers.run({.list = &avatars.list, .tick = tick, .dt = kPeriodS, .period_s = kPeriodS,
                         .lod_avatars = deciding ? std::span(lod_avatars) : std::span<AvatarSim*>(),
                         .lod_rates = lod_rates, .lod_auto = lod_auto});
        bounds_seen.emplace_back(workers.bounds().begin(), workers.bounds().end());
        frame_count += r.frames;
        if (deciding) {
          ASSERT_EQ(r.gathered, want.size()) << tick;
          for (std::size_t i = 0; i < want.size(); ++i) {
            EXPECT_EQ(lod_avatars[i], want[i].first) << tick << " " << i;
            EXPECT_EQ(lod_rates[i], want[i].second) << tick << " " << i;
            EXPECT_EQ(lod_auto[i], want[i].first->lod_auto()) << tick << " " << i;
          }
        } else {
          EXPECT_EQ(r.gathered, 0u);
        }
        take_frames(avatars.list, tick, frames);
      }
      workers.stop();
      EXPECT_EQ(frame_count, expected.size());
      ASSERT_EQ(frames.size(), expected.size());
      for (const auto& [key, bytes] : expected) {
        const auto it = frames.find(key);
        ASSERT_NE(it, frames.end()) << "avatar " << std::get<0>(key) << " tick " << std::get<2>(key);
        ASSERT_EQ(it->second, bytes) << "avatar " << std::get<0>(key) << " kind " << std::get<1>(key) << " tick "
                                     << std::get<2>(key);
      }
      if (threads > 1) {
        EXPECT_TRUE(std::any_of(bounds_seen.begin(), bounds_seen.end(), [&](const auto& b) { return b != bounds_seen.front(); }))
            << "the partition never followed the costs";
      }
    }
  }
}

// More threads than avatars, an empty list, a list that grows and shrinks
// between ticks: every avatar still runs once per tick.
TEST(TickWorkers, EveryAvatarRunsOnceWhateverTheListsSize) {
  const std::vector<LoadedAvatar> scene = mixed_scene(3, {5, 12});
  Avatars avatars(scene, std::array{StreamKind::kTrsQ});
  TickWorkers workers(4, 3);  // room for fewer avatars than the list holds at times
  workers.start();
  AvatarList list;
  const std::vector<std::size_t> sizes{0, 1, 2, 5, 5, 3, 5, 0, 4};
  for (uint64_t tick = 1; tick <= 3 * sizes.size(); ++tick) {
    const std::size_t n = sizes[tick % sizes.size()];
    list.by_id.assign(avatars.list.by_id.begin(), avatars.list.by_id.begin() + std::ptrdiff_t(n));
    const TickWorkResult r = workers.run(no_gather(list, tick));
    EXPECT_EQ(r.frames, n) << tick;  // one TRS_Q frame per avatar, each at rate 1
    for (std::size_t i = 0; i < n; ++i) {
      const PoseStream::Slot* s = list.by_id[i]->stream(StreamKind::kTrsQ).take_latest();
      ASSERT_NE(s, nullptr) << tick << " " << i;
    }
    ASSERT_EQ(workers.bounds().back(), n);
    ASSERT_TRUE(std::is_sorted(workers.bounds().begin(), workers.bounds().end()));
  }
}

// A worker that is late takes nothing from the tick: the others claim its
// range. Before start() the team runs its parts one after another on the
// caller (ThreadTeam), so worker 0 finds workers 1 and 2 not yet begun and
// runs their ranges as well, several chunks each: every avatar still runs
// once, the gather (across chunks, and a removed avatar's slot) is the
// list in id order, and the avatars taken over are those outside range 0.
TEST(TickWorkers, AWorkerThatHasNotStartedLeavesItsRangeToTheOthers) {
  auto loaded = load_scene(demo_scene(int(5 * kClaimAvatars)));
  ASSERT_TRUE(loaded);
  Avatars avatars(*loaded, std::array{StreamKind::kTrsQ});
  avatars.list.by_id[kClaimAvatars + 3] = nullptr;  // a removed avatar, in a chunk that is taken over
  const std::size_t count = avatars.list.by_id.size();
  TickWorkers workers(3, count);  // not started
  std::vector<AvatarSim*> lod_avatars(count);
  std::vector<uint8_t> lod_rates(count), lod_auto(count);
  std::vector<AvatarSim*> want;
  for (AvatarSim* a : avatars.list.by_id)
    if (a != nullptr) want.push_back(a);
  for (uint64_t tick = 1; tick <= 2 * kLodAdjustTicks; ++tick) {
    const std::vector<std::size_t> bounds(workers.bounds().begin(), workers.bounds().end());
    const TickWorkResult r = workers.run({.list = &avatars.list, .tick = tick, .dt = kPeriodS, .period_s = kPeriodS,
                                          .lod_avatars = lod_avatars, .lod_rates = lod_rates, .lod_auto = lod_auto});
    EXPECT_EQ(r.frames, want.size()) << tick;  // one TRS_Q frame per avatar, each at rate 1
    for (AvatarSim* a : want) {
      ASSERT_NE(a->stream(StreamKind::kTrsQ).take_latest(), nullptr) << tick << " " << a->id();
    }
    if (tick > 1) {  // the first tick partitions the list
      const auto outside_range_0 = std::size_t(std::count_if(
          avatars.list.by_id.begin() + std::ptrdiff_t(bounds[1]), avatars.list.by_id.end(), [](AvatarSim* a) { return a != nullptr; }));
      EXPECT_EQ(r.taken_over, outside_range_0) << tick;
    }
    ASSERT_EQ(r.gathered, want.size()) << tick;
    EXPECT_TRUE(std::equal(want.begin(), want.end(), lod_avatars.begin())) << tick;
  }
}

namespace {

// The CPUs the kernel lets thread `tid` run on (0: the caller).
std::vector<int> allowed_cpus(pid_t tid) {
  cpu_set_t set;
  CPU_ZERO(&set);
  std::vector<int> cpus;
  if (sched_getaffinity(tid, sizeof set, &set) != 0) return cpus;
  for (int cpu = 0; cpu < CPU_SETSIZE; ++cpu)
    if (CPU_ISSET(cpu, &set)) cpus.push_back(cpu);
  return cpus;
}

// This process's threads by name, from /proc.
std::map<std::string, pid_t> threads_by_name() {
  std::map<std::string, pid_t> named;
  for (const auto& task : std::filesystem::directory_iterator("/proc/self/task")) {
    std::ifstream comm(task.path() / "comm");
    std::string name;
    if (std::getline(comm, name)) named[name] = pid_t(std::stoi(task.path().filename().string()));
  }
  return named;
}

}  // namespace

// Pinned (the default), tick thread k may run only on the k-th CPU the
// process may use, as the kernel reports each thread's affinity; unpinned,
// or with more tick threads than those CPUs, each keeps the process's.
TEST(TickWorkers, EachTickThreadRunsOnItsOwnCpu) {
  const std::vector<int> process = allowed_cpus(0);
  ASSERT_FALSE(process.empty());
  const int fit = int(std::min<std::size_t>(process.size(), 3));  // as many threads as CPUs, up to 3
  for (const std::pair<int, bool>& run : {std::pair{fit, true}, std::pair{fit, false}, std::pair{int(process.size()) + 1, true}}) {
    const int threads = run.first;
    const bool pin = run.second;
    const bool pinned = pin && threads > 1 && std::size_t(threads) <= process.size();
    SCOPED_TRACE(::testing::Message() << threads << " threads, pin " << pin);
    TickWorkers workers(threads, 4, pin);
    workers.start();
    // Each thread pins itself, then names itself: once named, it is pinned.
    const auto all_named = [&](const std::map<std::string, pid_t>& named) {
      for (int k = 1; k < threads; ++k)
        if (!named.contains(std::string(kTickThreadName) + std::to_string(k))) return false;
      return true;
    };
    auto named = threads_by_name();
    for (const auto give_up = std::chrono::steady_clock::now() + 5s; !all_named(named) && std::chrono::steady_clock::now() < give_up;
         named = threads_by_name())
      std::this_thread::sleep_for(1ms);
    for (int k = 1; k < threads; ++k) {
      const auto it = named.find(std::string(kTickThreadName) + std::to_string(k));
      ASSERT_NE(it, named.end()) << k;
      EXPECT_EQ(allowed_cpus(it->second), pinned ? std::vector<int>{process[std::size_t(k)]} : process) << k;
    }
    std::vector<int> caller;
    std::thread([&] {
      workers.pin_caller();
      caller = allowed_cpus(0);
    }).join();
    EXPECT_EQ(caller, pinned ? std::vector<int>{process.front()} : process);
    workers.stop();
  }
}

// Three started threads over ten chunks with removed avatars' slots, every
// tick a decision tick: whoever claims what, every avatar runs once per
// tick and the gather is the list in id order (under TSan, a data race
// between claims shows here).
TEST(TickWorkers, ThreadsClaimingConcurrentlyRunEachAvatarOnceAndGatherInIdOrder) {
  auto loaded = load_scene(demo_scene(int(10 * kClaimAvatars)));
  ASSERT_TRUE(loaded);
  Avatars avatars(*loaded, std::array{StreamKind::kTrsQ});
  for (std::size_t i = 5; i < avatars.list.by_id.size(); i += 23) avatars.list.by_id[i] = nullptr;
  const std::size_t count = avatars.list.by_id.size();
  std::vector<AvatarSim*> want;
  for (AvatarSim* a : avatars.list.by_id)
    if (a != nullptr) want.push_back(a);
  TickWorkers workers(3, count);
  workers.start();
  std::vector<AvatarSim*> lod_avatars(count);
  std::vector<uint8_t> lod_rates(count), lod_auto(count);
  std::map<const AvatarSim*, uint32_t> last_sequence;
  for (uint64_t tick = 1; tick <= 3 * kLodAdjustTicks; ++tick) {
    const TickWorkResult r = workers.run({.list = &avatars.list, .tick = tick, .dt = kPeriodS, .period_s = kPeriodS,
                                          .lod_avatars = lod_avatars, .lod_rates = lod_rates, .lod_auto = lod_auto});
    EXPECT_EQ(r.frames, want.size()) << tick;
    for (AvatarSim* a : want) {
      const PoseStream::Slot* s = a->stream(StreamKind::kTrsQ).take_latest();
      ASSERT_NE(s, nullptr) << tick << " " << a->id();
      // One frame per avatar per tick, never two: the sequence moves by one.
      if (tick > 1) {
        EXPECT_EQ(s->sequence, last_sequence[a] + 1) << tick << " " << a->id();
      }
      last_sequence[a] = s->sequence;
    }
    ASSERT_EQ(r.gathered, want.size()) << tick;
    EXPECT_TRUE(std::equal(want.begin(), want.end(), lod_avatars.begin())) << tick;
  }
  workers.stop();
}

// Slots at and past the workers' capacity (ids are not reused: a long run of
// adds and removes reaches them) are gathered too, after those below it.
TEST(TickWorkers, GathersAvatarsInSlotsPastTheCapacity) {
  auto loaded = load_scene(demo_scene(32));
  ASSERT_TRUE(loaded);
  Avatars avatars(*loaded, std::array{StreamKind::kTrsQ});
  for (int threads : {1, 2}) {
    SCOPED_TRACE(threads);
    AvatarList list;
    list.by_id.assign(40, nullptr);  // 40 removed avatars' slots, then 32 live ones
    list.by_id.insert(list.by_id.end(), avatars.list.by_id.begin(), avatars.list.by_id.end());
    list.by_id[3] = avatars.list.by_id[0];  // and one below the capacity, gathered first
    list.by_id[40] = nullptr;
    TickWorkers workers(threads, 32);
    workers.start();
    std::vector<AvatarSim*> lod_avatars(32);
    std::vector<uint8_t> lod_rates(32), lod_auto(32);
    const TickWorkResult r = workers.run({.list = &list, .tick = kLodAdjustTicks, .dt = kPeriodS, .period_s = kPeriodS,
                                          .lod_avatars = lod_avatars, .lod_rates = lod_rates, .lod_auto = lod_auto});
    ASSERT_EQ(r.gathered, 32u);
    EXPECT_TRUE(std::equal(avatars.list.by_id.begin(), avatars.list.by_id.end(), lod_avatars.begin()));
    workers.stop();
  }
}

// Against a brute-force search over every split into 2 and 3 ranges: no
// range of the result costs more than the best split's costliest range plus
// one item (the boundary rounds to whole items), or that divided by
// 1 - kRebalanceMinGain when the old boundaries are kept.
TEST(TickWorkers, PartitionIsWithinOneItemOfTheBestContiguousSplit) {
  std::mt19937 rng(5);
  std::lognormal_distribution<float> cost(0, 1);
  for (int trial = 0; trial < 60; ++trial) {
    const std::size_t items = 2 + std::size_t(trial) * 5, ranges = trial % 2 ? 3 : 2;
    std::vector<float> item_cost(items);
    for (float& c : item_cost) c = cost(rng);
    if (trial % 3 == 0) std::sort(item_cost.rbegin(), item_cost.rend());  // the costly ones together
    std::vector<double> prefix(items + 1);  // prefix[i]: items [0, i)
    for (std::size_t i = 0; i < items; ++i) prefix[i + 1] = prefix[i] + item_cost[i];
    const auto range_cost = [&](std::size_t lo, std::size_t hi) { return prefix[hi] - prefix[lo]; };
    double best = 1e300;
    for (std::size_t a = 0; a <= items; ++a)
      for (std::size_t b = ranges == 3 ? a : items; b <= items; ++b)
        best = std::min(best, std::max({range_cost(0, a), range_cost(a, b), ranges == 3 ? range_cost(b, items) : 0.0}));
    std::vector<std::size_t> bounds(ranges + 1), next(ranges + 1);
    for (std::size_t k = 0; k <= ranges; ++k) bounds[k] = items * k / ranges;
    const bool moved = rebalance_partition(item_cost, items, bounds, next);
    if (!moved) {
      EXPECT_EQ(next, bounds);
    }
    ASSERT_EQ(next.front(), 0u);
    ASSERT_EQ(next.back(), items);
    ASSERT_TRUE(std::is_sorted(next.begin(), next.end()));
    double worst = 0;
    for (std::size_t w = 0; w < ranges; ++w) worst = std::max(worst, range_cost(next[w], next[w + 1]));
    const double largest = *std::max_element(item_cost.begin(), item_cost.end());
    EXPECT_LE(worst, (moved ? 1 : 1 / (1 - kRebalanceMinGain)) * (best + largest) * (1 + 1e-6)) << "trial " << trial;
  }
}

TEST(TickWorkers, PartitionMovesToTheEqualCostItem) {
  // 50 items of cost 3, then 50 of cost 1, two ranges: half the total (200)
  // lies between item 33 (sum 99) and 34 (sum 102); 99 is nearer.
  std::vector<float> costs(100, 1.0f);
  std::fill_n(costs.begin(), 50, 3.0f);
  std::vector<std::size_t> next(3);
  EXPECT_TRUE(rebalance_partition(costs, 100, std::vector<std::size_t>{0, 50, 100}, next));
  EXPECT_EQ(next, (std::vector<std::size_t>{0, 33, 100}));
  // Unmeasured items (past the costs) count at the mean, 2: 3 3 1 1 | 2 2 2 2.
  EXPECT_TRUE(rebalance_partition(std::vector<float>{3, 3, 1, 1}, 8, std::vector<std::size_t>{0, 2, 8}, next));
  EXPECT_EQ(next, (std::vector<std::size_t>{0, 4, 8}));
  // One costly item cannot be split: moving it only moves the cost, so
  // nothing moves (and nothing takes turns).
  EXPECT_FALSE(rebalance_partition(std::vector<float>{1, 100}, 2, std::vector<std::size_t>{0, 1, 2}, next));
  EXPECT_EQ(next, (std::vector<std::size_t>{0, 1, 2}));
  // Within the minimum gain of balanced: nothing moves.
  EXPECT_FALSE(rebalance_partition(std::vector<float>{10, 10, 10, 10, 11}, 5, std::vector<std::size_t>{0, 2, 5}, next));
  EXPECT_EQ(next, (std::vector<std::size_t>{0, 2, 5}));
}

TEST(TickWorkers, ThreadCountOutOfRangeIsAnError) {
  for (int bad : {0, -1, kMaxTickThreads + 1}) {
    const auto r = check_tick_threads(bad);
    ASSERT_FALSE(r) << bad;
    EXPECT_NE(r.error().find(std::to_string(bad)), std::string::npos) << r.error();
    EXPECT_NE(r.error().find(std::to_string(kMaxTickThreads)), std::string::npos) << r.error();
  }
  EXPECT_EQ(check_tick_threads(1).value_or(0), 1);
  EXPECT_EQ(check_tick_threads(kMaxTickThreads).value_or(0), kMaxTickThreads);
  EXPECT_GE(default_tick_threads(), 1);
  EXPECT_LE(default_tick_threads(), kMaxTickThreads);
  // An embedding's ServerOptions: listen() refuses it before opening a port.
  auto loaded = load_scene(demo_scene(1));
  ASSERT_TRUE(loaded);
  ServerOptions opt;
  opt.port = 0;
  opt.handle_signals = false;
  opt.tick_threads = 0;
  ServerApp app(*loaded, opt);
  const auto port = app.listen();
  ASSERT_FALSE(port);
  EXPECT_NE(port.error().find("tick_threads"), std::string::npos) << port.error();
}

// CONVENTIONS.md 10 with workers: a tick is late when its last worker ends
// after the next deadline. Avatar 0 is a 2-joint rig (the tick thread's home
// range), avatar 1 a large one (the worker's; one avatar cannot be split).
// The tick thread usually takes avatar 1 over before the worker has woken,
// so what this shows is the loop's measure, end after the join against the
// next deadline, on two threads; that run() waits for every chunk is
// AWorkerThatHasNotStarted... and FramesAreBitForBit's. The period is set
// from the work this test measures: at a 20th of the fastest tick (which a
// busy machine may have slowed), every tick is late; at 25 times the
// median, none is (but one the machine stalls).
TEST(TickWorkers, LateWhenTheLastWorkerEndsAfterTheNextDeadline) {
  const std::vector<LoadedAvatar> ordered = mixed_scene(0, {2, 300});
  const auto all_kinds = std::array{StreamKind::kMat43Local, StreamKind::kMat43Model, StreamKind::kMat43Palette,
                                    StreamKind::kTrsF32, StreamKind::kTrsQ};
  // The fastest of a few ticks bounds the tick's work from below (a loaded
  // machine only slows it), the median is the typical one.
  double fastest_s = 0, median_s = 0;
  {
    Avatars probe(ordered, all_kinds);
    TickWorkers workers(2, probe.list.by_id.size());
    workers.start();
    std::vector<double> times;
    for (uint64_t tick = 1; tick <= 9; ++tick) {
      const auto t0 = std::chrono::steady_clock::now();
      workers.run(no_gather(probe.list, tick));
      times.push_back(std::chrono::duration<double>(std::chrono::steady_clock::now() - t0).count());
    }
    std::sort(times.begin(), times.end());
    fastest_s = times.front();
    median_s = times[times.size() / 2];
  }
  ASSERT_GT(fastest_s, 0);
  for (const bool late : {true, false}) {
    SCOPED_TRACE(late ? "period = fastest work / 20" : "period = 25 x median work");
    Avatars avatars(ordered, all_kinds);
    std::vector<AvatarSim*> by_id = avatars.list.by_id;
    TickAvatars tick_avatars(by_id);
    CommandQueue commands;
    TickNotifier notifier;
    ServerStats stats;
    const int hz = late ? std::max(1, int(20 / fastest_s)) : std::clamp(int(1 / (25 * median_s)), 1, 30);
    TickLoop loop(tick_avatars, commands, notifier, stats, hz, 1.0, 0, 2);
    ASSERT_EQ(loop.tick_threads(), 2);
    loop.start();
    const auto until = std::chrono::steady_clock::now() + std::max(300ms, std::chrono::milliseconds(10 * 1000 / hz));
    while (std::chrono::steady_clock::now() < until && stats.ticks.load() < (late ? 30u : 8u)) std::this_thread::sleep_for(5ms);
    loop.stop();
    const uint64_t ticks = stats.ticks.load();
    ASSERT_GE(ticks, 3u);
    if (late) {
      EXPECT_EQ(stats.late_ticks.load(), ticks);
      EXPECT_GE(stats.skipped_ticks.load(), ticks);  // each late tick skips at least the deadline it missed
    } else {
      // One tick the shared machine stalls for 25 medians is the machine's;
      // a tick that counted the workers wrongly would make every tick late.
      EXPECT_LE(stats.late_ticks.load(), 1u);
      EXPECT_LE(stats.skipped_ticks.load(), 2u);
    }
  }
}

// The whole server with three tick threads, on 127.0.0.1 port 0: a client
// subscribed to every avatar gets each one's frames in sequence, whichever
// worker encoded them: growing by one from tick to tick (CONVENTIONS.md 8),
// except across frames the server counted as dropped. Bounded: about half a
// second of frames, 3 s at most.
TEST(TickWorkers, ServerWithWorkersStreamsEveryAvatarInSequence) {
  constexpr int kAvatars = 7;
  test::TestServer s(kAvatars, 60, [](ServerOptions& o) { o.tick_threads = 3; });
  client::Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(c.handshake("tick-workers-test", 2000ms));
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars = {true, {}};
  ASSERT_TRUE(c.send_request(sub));
  std::map<uint32_t, std::vector<proto::PoseHeader>> frames;
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  const auto enough = [&] {
    if (frames.size() < std::size_t(kAvatars)) return false;
    for (const auto& [id, f] : frames)
      if (f.size() < 30) return false;
    return true;
  };
  while (!enough() && std::chrono::steady_clock::now() < deadline) {
    auto m = c.read(200ms);
    if (!m || m->type != proto::MessageType::kPose) continue;
    auto h = proto::decode_pose_header(m->body);
    ASSERT_TRUE(h);
    frames[h->avatar_id].push_back(*h);
  }
  ASSERT_EQ(frames.size(), std::size_t(kAvatars));
  // A fan-out the I/O thread misses (not scheduled between two ticks on a
  // loaded machine) replaces one unsent frame per avatar: a sequence gap,
  // which the server counts as dropped before it sends the later frame. Every
  // gap must be counted (the server counts drops for all avatars together,
  // so the check is on totals), and more than a tenth of the frames lost is
  // not scheduling.
  uint64_t gaps = 0, received = 0;
  for (const auto& [id, f] : frames) {
    ASSERT_GE(f.size(), 30u) << "avatar " << id;
    received += f.size();
    for (std::size_t i = 1; i < f.size(); ++i) {
      const auto step = int32_t(f[i].sequence - f[i - 1].sequence);  // serial arithmetic: backwards is negative
      EXPECT_GT(step, 0) << "avatar " << id << " frame " << i;
      if (step > 0) gaps += uint64_t(step - 1);
      EXPECT_GT(f[i].tick, f[i - 1].tick) << "avatar " << id << " frame " << i;
    }
  }
  const uint64_t dropped = s.app->stats().dropped_frames.load();
  EXPECT_LE(gaps, dropped);
  EXPECT_LE(dropped, received / 10);
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(c.send_request(stats));
  auto st = c.await_reply("stats", 3000ms, [](const client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  EXPECT_EQ((*st)["tick_threads"], 3);
}
