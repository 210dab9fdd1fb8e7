// One server tick (advance + sample + TRS_Q encode of every avatar, run by a
// one-thread TickWorkers as the server's tick runs it; model space and the
// palette are computed only for a matrix stream's subscribers, and
// BM_TickPalette adds one) for 1, 100 and 1,000 avatars of the demo humanoid
// and of 64/256-joint rigs, against the naive baseline (bench_rig.h: sample,
// model space, palette) for the same avatars in the same run; and for 12,000
// demo avatars, far more state than the cache holds (the tick waits for
// memory), without a naive run. s_per_joint = time per joint per tick. Argument
// simd: the SIMD path forced (1 = sse2, 2 = avx2).
#include <benchmark/benchmark.h>

#include <map>
#include <tuple>

#include "bench/bench_rig.h"
#include "bench/per_joint_counter.h"
#include "bench/simd_arg.h"
#include "server/avatar_sim.h"
#include "server/scene.h"
#include "server/tick_workers.h"

using namespace posecast;

namespace {

struct Fleet {
  anim::RigDocument doc;
  std::shared_ptr<const anim::GltfAsset> asset;
  std::vector<std::unique_ptr<server::AvatarSim>> avatars;
  bench::NaiveRig naive;
  // On across benchmark runs and repetitions: each avatar's next update is
  // scheduled by tick, and a tick number that started again would find none due.
  uint64_t tick = 0;
  std::vector<server::StreamSubscriber> fills;  // BM_TickLod4's fill subscribers
  server::AvatarList list;
  std::unique_ptr<server::TickWorkers> workers;

  Fleet(anim::RigDocument d, int count, uint8_t lod = proto::kLodAuto, bool palette = false) : doc(std::move(d)), naive(doc) {
    asset = std::make_shared<const anim::GltfAsset>(*anim::import_gltf_memory(anim::write_glb(doc), "bench.glb"));
    for (int i = 0; i < count; ++i) {
      server::LoadedAvatar la;
      la.spec.name = "a";
      la.spec.name += std::to_string(i);  // not "a" + ...: GCC 12 warns falsely (-Wrestrict)
      la.spec.phase = double(i) * 0.618;
      la.spec.lod = lod;
      la.asset = asset;
      la.source = "bench.glb";
      // One layout for all, as the server's instances of one file share theirs.
      avatars.push_back(std::make_unique<server::AvatarSim>(uint32_t(i), la, avatars.empty() ? nullptr : avatars.front().get()));
      subscribe(server::StreamKind::kTrsQ);  // one subscriber: every avatar is encoded once per tick
      if (palette) subscribe(server::StreamKind::kMat43Palette);
      list.by_id.push_back(avatars.back().get());
    }
    workers = std::make_unique<server::TickWorkers>(1, list.by_id.size());
  }
  void subscribe(server::StreamKind k) {
    avatars.back()->enable_stream(k).subscribers = 1;
  }
  std::size_t joints() const { return asset->skins[0].skeleton.joint_count(); }
  // The next tick of every avatar, as the tick loop runs it.
  void run_tick() {
    ++tick;
    server::TickWork work;
    work.list = &list;
    work.tick = tick;
    work.dt = work.period_s = 1.0 / 30;
    (void)workers->run(work);
  }
};

Fleet& fleet(int rig, int count, bool palette = false) {
  static std::map<std::tuple<int, int, bool>, std::unique_ptr<Fleet>> cache;
  auto& f = cache[{rig, count, palette}];
  if (!f)
    f = std::make_unique<Fleet>(rig == 0 ? anim::make_demo_humanoid() : bench::make_bench_rig(rig == 1 ? 64 : 256), count,
                                proto::kLodAuto, palette);
  return *f;
}

void label(benchmark::State& state, int rig) {
  static const char* names[] = {"demo", "64j", "256j"};
  state.SetLabel(names[rig]);
}

void run_fleet(benchmark::State& state, bool palette) {
  const bench::SimdPathArg simd(state, 2);
  if (!simd.ok()) return;
  Fleet& f = fleet(int(state.range(0)), int(state.range(1)), palette);
  for (auto _ : state) {
    f.run_tick();
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, f.joints() * f.avatars.size());
  label(state, int(state.range(0)));
}

void BM_Tick(benchmark::State& state) { run_fleet(state, false); }
// Every avatar with a palette subscriber beside the TRS_Q one (a skinning
// client): the tick also computes model space and the palette (issue 14's
// "full tick") and encodes one MAT43 palette frame.
void BM_TickPalette(benchmark::State& state) { run_fleet(state, true); }

// Level of detail: 100 demo avatars at lod 4, without (fill 0) and with
// (fill 1) a fill subscriber on their stream (PROTOCOL.md §6 "Interpolated
// frames"): a quarter are updated each tick; with fill the update also
// samples one ahead and the other three quarters' frames are interpolated.
// Per joint of every avatar per tick: compare with BM_Tick/rig:0/avatars:100
// (every avatar updated every tick) in the same run.
void BM_TickLod4(benchmark::State& state) {
  static std::map<bool, std::unique_ptr<Fleet>> cache;
  const bool fill = state.range(0) != 0;
  auto& f = cache[fill];
  if (!f) {
    f = std::make_unique<Fleet>(anim::make_demo_humanoid(), 100, uint8_t(4));
    for (auto& a : f->avatars)
      if (fill) f->fills.push_back(a->subscribe_fill(server::StreamKind::kTrsQ));
  }
  for (auto _ : state) {
    f->run_tick();
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, f->joints() * f->avatars.size());
  state.SetLabel(fill ? "demo lod4 fill" : "demo lod4");
}

void BM_TickNaive(benchmark::State& state) {
  Fleet& f = fleet(int(state.range(0)), int(state.range(1)));
  struct Buffers { std::vector<glm::mat4> models, palette; double t; };
  std::vector<Buffers> bufs(f.avatars.size());
  for (std::size_t i = 0; i < bufs.size(); ++i)
    bufs[i] = {std::vector<glm::mat4>(f.naive.parents.size()), std::vector<glm::mat4>(f.naive.joint_nodes.size()), double(i) * 0.618};
  const double duration = f.asset->skins[0].clips[0].duration;
  for (auto _ : state) {
    for (auto& b : bufs) {
      b.t += 1.0 / 30;
      f.naive.update(float(std::fmod(b.t, duration)), b.models, b.palette);
      benchmark::DoNotOptimize(b.palette.data());
    }
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, f.joints() * f.avatars.size());
  label(state, int(state.range(0)));
}

}  // namespace

BENCHMARK(BM_Tick)
    ->ArgsProduct({{0, 1, 2}, {1, 100, 1000}, {bench::kSse2Arg, bench::kAvx2Arg}})
    ->ArgNames({"rig", "avatars", "simd"})->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_Tick)->Args({0, 12000, bench::kAvx2Arg})->ArgNames({"rig", "avatars", "simd"})->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_TickPalette)
    ->ArgsProduct({{0, 1}, {1, 1000}, {bench::kSse2Arg, bench::kAvx2Arg}})
    ->ArgNames({"rig", "avatars", "simd"})->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_TickLod4)->Arg(0)->Arg(1)->ArgName("fill")->Unit(benchmark::kMicrosecond);
BENCHMARK(BM_TickNaive)->ArgsProduct({{0, 1, 2}, {1, 100, 1000}})->ArgNames({"rig", "avatars"})->Unit(benchmark::kMicrosecond);

BENCHMARK_MAIN();
