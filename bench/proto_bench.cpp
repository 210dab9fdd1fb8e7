// Encode / decode cost per joint and bytes per frame for each encoding, on
// the demo humanoid (walk) and on 64- and 256-joint bench rigs. Counters:
// bytes_per_frame, kbit_per_s_30hz (payload + framing), s_per_joint.
// BM_UdpDelta*: the UDP delta datagrams (PROTOCOL.md §12) over two seconds of
// 30 Hz frames, each coded against the frame `age` ticks before it (1: every
// frame acknowledged before the next is sent; 5: a 160 ms round trip), on the
// demo walk, the 64-joint rig and the demo standing still.
// BM_UpdateAndEncode: issue 14 item 4's full update of one avatar (advance,
// sample, model space, palette, TRS_Q encode).
#include <benchmark/benchmark.h>

#include "anim/playback.h"
#include "anim/pose.h"
#include "bench/bench_rig.h"
#include "bench/per_joint_counter.h"
#include "bench/simd_arg.h"
#include "proto/describe.h"
#include "proto/framing.h"
#include "proto/pose_frame.h"
#include "proto/udp_datagram.h"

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
  const bench::SimdPathArg simd(state, 2);
  if (!simd.ok()) return;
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

// Issue 14 item 4's "full tick" of one avatar with the library's jobs, in
// the order the old server tick ran them: advance the clock, sample, model
// space, the palette, TRS_Q encode. The server's own tick (bench_tick)
// computes model space and the palette only for a matrix stream's
// subscribers. Per joint as bench_tick counts (the demo's 22 joints).
void BM_UpdateAndEncode(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 1);
  if (!simd.ok()) return;
  Subject& s = subject(int(state.range(0)));
  std::vector<std::byte> buf(max_pose_bytes(s.layout, Encoding::kTrsQ));
  const PoseHeader h = header_for(Encoding::kTrsQ);
  const anim::Clip& clip = s.skin.clips[0];
  anim::PlaybackClock clock;
  for (auto _ : state) {
    clock.advance(1.0 / 30);
    anim::update_pose(s.skin.skeleton, clip, clock.sample_time(clip.duration), s.pose);
    benchmark::DoNotOptimize(*encode_pose(s.layout, h, {s.pose.locals, s.pose.palette}, buf));
    benchmark::ClobberMemory();
  }
  bench::set_per_joint_time(state, s.skin.skeleton.joint_count());
  label(state, int(state.range(0)), Encoding::kTrsQ);
}

void BM_Decode(benchmark::State& state) {
  const bench::SimdPathArg simd(state, 2);
  if (!simd.ok()) return;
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

// Two seconds of 30 Hz frames: locals and their quantized nodes.
struct DeltaRun {
  static constexpr int kFrames = 60;
  std::vector<std::vector<anim::Transform>> locals;
  std::vector<std::vector<QuantizedNode>> quantized;
  DeltaRun(int which, bool still) {
    Subject& s = subject(which);
    const FixedScales f(s.layout.quantization);
    for (int i = 0; i < kFrames; ++i) {
      anim::update_pose(s.skin.skeleton, s.skin.clips[0], still ? 0.3f : 0.3f + float(i) / 30.0f, s.pose);
      locals.emplace_back(s.pose.locals.begin(), s.pose.locals.end());
      std::vector<QuantizedNode> q;
      for (uint16_t n = 0; n < s.layout.node_count; ++n)
        q.push_back(quantize_node(s.layout.quantization, f, locals.back()[n], s.layout.rest_translations[n]));
      quantized.push_back(std::move(q));
    }
  }
};

const DeltaRun& delta_run(int which) {  // 0 demo walking, 1 = 64 joints, 2 = demo standing still
  static const DeltaRun demo(0, false), r64(1, false), still(0, true);
  return which == 0 ? demo : which == 1 ? r64 : still;
}

int delta_rig(int which) { return which == 1 ? 1 : 0; }

void delta_label(benchmark::State& state, int which, int age) {
  static const char* names[] = {"demo", "64j", "still"};
  state.SetLabel(std::string(names[which]) + " DELTA age " + std::to_string(age));
}

PoseDatagramHeader delta_header(const PoseLayout& l, int frame, int age, uint16_t range) {
  const NodeRange r = datagram_range(l, range);
  return {.sequence = uint32_t(frame), .encoding = Encoding::kDelta, .baseline_age = uint16_t(age),
          .node_count = l.node_count, .range_first = r.first, .range_count = r.count};
}

// Encode as the server does per avatar and tick: quantize once, then code
// every range against the baseline.
void BM_UdpDeltaEncode(benchmark::State& state) {
  const int which = int(state.range(0)), age = int(state.range(1));
  Subject& s = subject(delta_rig(which));
  const DeltaRun& run = delta_run(which);
  const FixedScales f(s.layout.quantization);
  std::vector<QuantizedNode> current(s.layout.node_count);
  std::byte buf[kMaxDatagramBytes];
  std::size_t bytes = 0, frames = 0;
  int i = age;
  for (auto _ : state) {
    const auto& locals = run.locals[i];
    for (uint16_t n = 0; n < s.layout.node_count; ++n)
      current[n] = quantize_node(s.layout.quantization, f, locals[n], s.layout.rest_translations[n]);
    for (uint16_t r = 0; r < datagram_range_count(s.layout); ++r) {
      bytes += *encode_pose_datagram(s.layout, delta_header(s.layout, i, age, r), current, run.quantized[i - age], buf);
      benchmark::DoNotOptimize(buf);
    }
    ++frames;
    if (++i == DeltaRun::kFrames) i = age;
  }
  const double per_frame = double(bytes) / double(frames);
  const double headers = double(datagram_range_count(s.layout) * kPoseDatagramHeaderBytes);
  state.counters["bytes_per_frame"] = per_frame;
  state.counters["bytes_per_joint"] = (per_frame - headers) / double(s.layout.joint_count);
  state.counters["datagram_bytes_per_joint"] = per_frame / double(s.layout.joint_count);
  state.counters["kbit_per_s_30hz"] = per_frame * 8 * 30 / 1000;
  bench::set_per_joint_time(state, s.layout.node_count);
  delta_label(state, which, age);
}

// Decode as the client does: the datagrams against the baseline, then the
// nodes to locals (what TRS_Q's decode outputs).
void BM_UdpDeltaDecode(benchmark::State& state) {
  const int which = int(state.range(0)), age = int(state.range(1));
  Subject& s = subject(delta_rig(which));
  const DeltaRun& run = delta_run(which);
  std::vector<std::vector<std::byte>> datagrams;  // per frame, its ranges back to back
  std::vector<std::vector<std::size_t>> sizes;
  for (int i = age; i < DeltaRun::kFrames; ++i) {
    datagrams.emplace_back();
    sizes.emplace_back();
    for (uint16_t r = 0; r < datagram_range_count(s.layout); ++r) {
      std::byte buf[kMaxDatagramBytes];
      const std::size_t n = *encode_pose_datagram(s.layout, delta_header(s.layout, i, age, r), run.quantized[i], run.quantized[i - age], buf);
      datagrams.back().insert(datagrams.back().end(), buf, buf + n);
      sizes.back().push_back(n);
    }
  }
  std::vector<QuantizedNode> out(s.layout.node_count);
  std::vector<anim::Transform> locals(s.layout.node_count);
  std::size_t k = 0;
  for (auto _ : state) {
    const int i = int(k) + age;
    std::span<const std::byte> rest(datagrams[k]);
    for (std::size_t n : sizes[k]) {
      auto h = decode_pose_datagram(s.layout, rest.first(n), run.quantized[i - age], out);
      benchmark::DoNotOptimize(h);
      rest = rest.subspan(n);
    }
    for (uint16_t n = 0; n < s.layout.node_count; ++n)
      locals[n] = dequantize_node(s.layout.quantization, out[n], s.layout.rest_translations[n]);
    benchmark::DoNotOptimize(locals.data());
    if (++k == datagrams.size()) k = 0;
  }
  bench::set_per_joint_time(state, s.layout.node_count);
  delta_label(state, which, age);
}

}  // namespace

BENCHMARK(BM_UdpDeltaEncode)->ArgsProduct({{0, 1, 2}, {1, 5}})->ArgNames({"rig", "age"});
BENCHMARK(BM_UdpDeltaDecode)->ArgsProduct({{0, 1, 2}, {1, 5}})->ArgNames({"rig", "age"});
// simd: the codec's path (TRS_Q's batches; the float encodings are scalar on both).
BENCHMARK(BM_Encode)
    ->ArgsProduct({{0, 1, 2}, {0, 1, 2}, {bench::kSse2Arg, bench::kAvx2Arg}})
    ->ArgNames({"rig", "enc", "simd"});
BENCHMARK(BM_Decode)
    ->ArgsProduct({{0, 1, 2}, {0, 1, 2}, {bench::kSse2Arg, bench::kAvx2Arg}})
    ->ArgNames({"rig", "enc", "simd"});
BENCHMARK(BM_UpdateAndEncode)->ArgsProduct({{0, 1, 2}, {bench::kSse2Arg, bench::kAvx2Arg}})->ArgNames({"rig", "simd"});

BENCHMARK_MAIN();
