// Per-avatar update (sample + local-to-model + palette) against the naive
// baseline, in the same run. Two cases (issue 2):
//  * hot:   one avatar updated again and again (its data stays in cache);
//  * fleet: 2,000 avatars of 64 joints, each with its own sampling state,
//           buffers and random phase, sharing one clip (memory-bound).
// Counter s_per_joint = time per joint (lower is better; 20n = 20 ns).
// Argument simd: the SIMD path forced for the run (1 = sse2, 2 = avx2).
#include <random>

#include <benchmark/benchmark.h>

#include "anim/local_to_model.h"
#include "anim/palette.h"
#include "anim/playback.h"
#include "anim/pose.h"
#include "bench/bench_rig.h"
#include "bench/per_joint_counter.h"
#include "bench/simd_arg.h"

using namespace posecast;

namespace {

constexpr double kTick = 1.0 / 30.0;
constexpr int kFleet = 2000;

struct Rig {
  anim::RigDocument doc;
  anim::SkinAsset asset;
  bench::NaiveRig naive;
  Rig(int joints, bool shared_times)
      : doc(bench::make_bench_rig(joints, 42, shared_times)), asset(bench::import_rig(doc)), naive(doc) {}
};

// Rigs whose tracks share key times (the usual export), and rigs whose tracks all differ.
const Rig& rig(int joints, bool shared_times = true) {
  static const Rig r64(64, true), r256(256, true), d64(64, false), d256(256, false);
  return shared_times ? (joints == 64 ? r64 : r256) : (joints == 64 ? d64 : d256);
}

void BM_Hot_Update(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 2);
  if (!simd.ok()) return;
  const Rig& r = rig(int(state.range(0)), state.range(1) != 0);
  const anim::Skeleton& sk = r.asset.skeleton;
  const anim::Clip& clip = r.asset.clips[0];
  anim::SkeletonPose pose(sk);
  anim::PlaybackClock clock;
  for (auto _ : state) {
    clock.advance(kTick);
    anim::update_pose(sk, clip, clock.sample_time(clip.duration), pose);
    benchmark::DoNotOptimize(pose.palette.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, sk.joint_count());
}

void BM_Hot_Naive(benchmark::State& state) {
  const Rig& r = rig(int(state.range(0)), state.range(1) != 0);
  std::vector<glm::mat4> models(r.naive.parents.size()), palette(r.naive.joint_nodes.size());
  anim::PlaybackClock clock;
  for (auto _ : state) {
    clock.advance(kTick);
    r.naive.update(clock.sample_time(2.0), models, palette);
    benchmark::DoNotOptimize(palette.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, r.naive.joint_nodes.size());
}

// Stages alone, hot, to show where the time goes.
void BM_Hot_Sampling(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 1);
  if (!simd.ok()) return;
  const Rig& r = rig(int(state.range(0)));
  anim::SkeletonPose pose(r.asset.skeleton);
  anim::PlaybackClock clock;
  for (auto _ : state) {
    clock.advance(kTick);
    anim::SamplingJob{.clip = &r.asset.clips[0], .time = clock.sample_time(2.0), .context = &pose.context, .output = pose.locals}.Run();
    benchmark::DoNotOptimize(pose.locals.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, r.asset.skeleton.joint_count());
}

void BM_Hot_LocalToModel(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 1);
  if (!simd.ok()) return;
  const Rig& r = rig(int(state.range(0)));
  anim::SkeletonPose pose(r.asset.skeleton);
  anim::update_pose(r.asset.skeleton, r.asset.clips[0], 0.5f, pose);
  for (auto _ : state) {
    anim::LocalToModelJob{.parents = r.asset.skeleton.parents, .locals = pose.locals, .models = pose.models}.Run();
    benchmark::DoNotOptimize(pose.models.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, r.asset.skeleton.joint_count());
}

// simd = 0: the scalar reference kernel (RunReference), else the path forced.
void BM_Hot_Palette(benchmark::State& state) {
  const bool reference = state.range(1) == 0;
  const bench::SimdPathArg simd(state, reference ? -1 : 1);
  if (!reference && !simd.ok()) return;
  const Rig& r = rig(int(state.range(0)));
  const anim::Skeleton& sk = r.asset.skeleton;
  anim::SkeletonPose pose(sk);
  anim::update_pose(sk, r.asset.clips[0], 0.5f, pose);
  const anim::PaletteJob job{.models = pose.models, .joint_nodes = sk.joint_nodes, .inverse_binds = sk.inverse_binds, .palette = pose.palette};
  for (auto _ : state) {
    if (reference) job.RunReference(); else job.Run();
    benchmark::DoNotOptimize(pose.palette.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, sk.joint_count());
}

void BM_Fleet_Update(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 0);
  if (!simd.ok()) return;
  const Rig& r = rig(64);
  const anim::Skeleton& sk = r.asset.skeleton;
  const anim::Clip& clip = r.asset.clips[0];
  std::vector<anim::SkeletonPose> poses;
  std::vector<anim::PlaybackClock> clocks(kFleet);
  std::mt19937 rng(1);
  for (int a = 0; a < kFleet; ++a) {
    poses.emplace_back(sk);
    clocks[a].time = std::uniform_real_distribution<double>(0, clip.duration)(rng);
  }
  for (auto _ : state) {
    for (int a = 0; a < kFleet; ++a) {
      clocks[a].advance(kTick);
      anim::update_pose(sk, clip, clocks[a].sample_time(clip.duration), poses[a]);
    }
    benchmark::DoNotOptimize(poses.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, std::size_t(kFleet) * sk.joint_count());
}

void BM_Fleet_Naive(benchmark::State& state) {
  const Rig& r = rig(64);
  struct Avatar { std::vector<glm::mat4> models, palette; anim::PlaybackClock clock; };
  std::vector<Avatar> fleet(kFleet);
  std::mt19937 rng(1);
  for (auto& a : fleet) {
    a.models.resize(r.naive.parents.size());
    a.palette.resize(r.naive.joint_nodes.size());
    a.clock.time = std::uniform_real_distribution<double>(0, 2.0)(rng);
  }
  for (auto _ : state) {
    for (auto& a : fleet) {
      a.clock.advance(kTick);
      r.naive.update(a.clock.sample_time(2.0), a.models, a.palette);
    }
    benchmark::DoNotOptimize(fleet.data());
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, std::size_t(kFleet) * r.naive.joint_nodes.size());
}

}  // namespace

constexpr int64_t kSse2 = bench::kSse2Arg, kAvx2 = bench::kAvx2Arg;
BENCHMARK(BM_Hot_Naive)->ArgsProduct({{64, 256}, {1, 0}})->ArgNames({"joints", "shared_times"});
BENCHMARK(BM_Hot_Update)->ArgsProduct({{64, 256}, {1, 0}, {kSse2, kAvx2}})->ArgNames({"joints", "shared_times", "simd"});
BENCHMARK(BM_Hot_Sampling)->ArgsProduct({{64, 256}, {kSse2, kAvx2}})->ArgNames({"joints", "simd"});
BENCHMARK(BM_Hot_LocalToModel)->ArgsProduct({{64, 256}, {kSse2, kAvx2}})->ArgNames({"joints", "simd"});
BENCHMARK(BM_Hot_Palette)->ArgsProduct({{64, 256}, {0, kSse2, kAvx2}})->ArgNames({"joints", "simd"});
BENCHMARK(BM_Fleet_Naive)->Unit(benchmark::kMillisecond);
BENCHMARK(BM_Fleet_Update)->Arg(kSse2)->Arg(kAvx2)->ArgName("simd")->Unit(benchmark::kMillisecond);

BENCHMARK_MAIN();
