// Encode / decode cost per joint and bytes per frame for each encoding, on
// the demo humanoid (walk) and on 64- and 256-joint bench rigs. Counters:
// bytes_per_frame, kbit_per_s_30hz (payload + framing), s_per_joint.
#include <benchmark/benchmark.h>

#include "anim/pose.h"
#include "bench/bench_rig.h"
#include "bench/per_joint_counter.h"
#include "proto/describe.h"
#include "proto/framing.h"
#include "proto/pose_frame.h"

using namespace posecast;
using namespace posecast::proto;

namespace {

struct Subject {
  anim::SkinAsset skin;
  SkeletonMessage skeleton;
  PoseLayout layout;
  anim::SkeletonPose pose;
  explicit Subject(const anim::RigDocument& doc)
      : skin(bench::import_rig(doc)),
        skeleton(describe_avatar(skin, {}, 0, "bench", "bench.glb")),
        layout(PoseLayout::from(skeleton)),
        pose(skin.skeleton) {
    anim::update_pose(skin.skeleton, skin.clips[0], 0.3f, pose);
  }
};

Subject& subject(int which) {  // 0 demo, 1 = 64 joints, 2 = 256 joints
  static Subject demo(anim::make_demo_humanoid()), r64(bench::make_bench_rig(64)), r256(bench::make_bench_rig(256));
  return which == 0 ? demo : which == 1 ? r64 : r256;
}

const Encoding kEncodings[] = {Encoding::kMat43F32, Encoding::kTrsF32, Encoding::kTrsQ};

PoseHeader header_for(Encoding e) {
  return {.encoding = e, .space = e == Encoding::kMat43F32 ? Space::kPalette : Space::kLocal};
}

void label(benchmark::State& state, int which, Encoding e) {
  static const char* names[] = {"demo", "64j", "256j"};
  state.SetLabel(std::string(names[which]) + " " + std::string(to_string(e)));
}

void BM_Encode(benchmark::State& state) {
  Subject& s = subject(int(state.range(0)));
  const Encoding e = kEncodings[state.range(1)];
  std::vector<std::byte> buf(max_pose_bytes(s.layout, e));
  const PoseHeader h = header_for(e);
  std::size_t size = 0;
  for (auto _ : state) {
    size = *encode_pose(s.layout, h, {s.pose.locals, s.pose.palette}, buf);
    benchmark::DoNotOptimize(buf.data());
  }
  const std::size_t entries = s.layout.entry_count(h.space);
  state.counters["bytes_per_frame"] = double(size);
  state.counters["bytes_per_joint"] = double(size - kHeaderBytes - kPoseHeaderBytes) / double(s.layout.joint_count);
  state.counters["kbit_per_s_30hz"] = double(size) * 8 * 30 / 1000;
  bench::set_per_joint_time(state, entries);
  label(state, int(state.range(0)), e);
}

void BM_Decode(benchmark::State& state) {
  Subject& s = subject(int(state.range(0)));
  const Encoding e = kEncodings[state.range(1)];
  std::vector<std::byte> buf(max_pose_bytes(s.layout, e));
  const PoseHeader h = header_for(e);
  buf.resize(*encode_pose(s.layout, h, {s.pose.locals, s.pose.palette}, buf));
  const auto body = split_message(buf)->body;
  std::vector<anim::Transform> locals(s.layout.node_count);
  std::vector<anim::Mat34> mats(s.layout.node_count);
  for (auto _ : state) {
    auto r = decode_pose(s.layout, body, {locals, mats});
    benchmark::DoNotOptimize(r);
    benchmark::DoNotOptimize(locals.data());
  }
  bench::set_per_joint_time(state, s.layout.entry_count(h.space));
  label(state, int(state.range(0)), e);
}

}  // namespace

BENCHMARK(BM_Encode)->ArgsProduct({{0, 1, 2}, {0, 1, 2}})->ArgNames({"rig", "enc"});
BENCHMARK(BM_Decode)->ArgsProduct({{0, 1, 2}, {0, 1, 2}})->ArgNames({"rig", "enc"});

BENCHMARK_MAIN();
