// StreamVerifier on streams built by the encoders, as a server would send
// them: a correct stream passes; an injected gap, a NaN and a wrong pose each
// fail. Also: MAT43 local frames decomposed back to TRS (the paper's method).
#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "anim/rig_document.h"
#include "anim/root_motion.h"
#include "client/stream_verifier.h"
#include "proto/describe.h"
#include "proto/framing.h"

using namespace posecast;
using namespace posecast::client;
using namespace std::chrono_literals;

namespace {

struct FakeStream {
  std::string path;
  std::optional<LocalReference> reference;
  proto::SkeletonMessage skeleton;
  proto::PoseLayout layout;
  std::vector<std::byte> skeleton_bytes;
  // Where frame k's sequence and tick numbers start (a restarted server starts elsewhere).
  uint32_t sequence_base = 0;
  uint64_t tick_base = 0;

  FakeStream() {
    path = (std::filesystem::path(::testing::TempDir()) / "verify_demo.glb").string();
    const auto glb = anim::write_glb(anim::make_demo_humanoid());
    std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(glb.data()), std::streamsize(glb.size()));
    reference = *LocalReference::load(path);
    skeleton = proto::describe_avatar(reference->skin(), reference->asset().clip_names, 0, "demo-0", "demo.glb");
    layout = proto::PoseLayout::from(skeleton);
    skeleton_bytes.resize(proto::measure(skeleton));
    (void)proto::encode(skeleton, skeleton_bytes);
  }

  // Frame k: sequence base + k, tick base + k, clip 0 sampled at `pose_time` but labelled `label_time`.
  std::vector<std::byte> frame(uint32_t k, proto::Encoding e, proto::Space s, float label_time, float pose_time) {
    const anim::SkeletonPose& p = reference->sample(0, pose_time);
    std::vector<anim::Mat34> joint_models;
    for (int32_t n : reference->skeleton().joint_nodes) joint_models.push_back(p.models[n]);
    std::vector<std::byte> buf(proto::max_pose_bytes(layout, e));
    const proto::PoseHeader h{.avatar_id = 0, .sequence = sequence_base + k, .tick = tick_base + k, .clip = 0, .encoding = e, .space = s, .sample_time = label_time};
    const std::span<const anim::Mat34> mats = s == proto::Space::kModel ? std::span<const anim::Mat34>(joint_models)
                                                                        : std::span<const anim::Mat34>(p.palette);
    buf.resize(*proto::encode_pose(layout, h, {p.locals, mats}, buf));
    return buf;
  }

  VerifyReport run(std::size_t n, proto::Encoding e, proto::Space s, const std::function<void(uint32_t, std::vector<std::byte>&)>& tamper,
                   const std::function<bool(uint32_t)>& skip = [](uint32_t) { return false; }) {
    StreamVerifier v(30, 1, {}, &*reference);
    const auto t0 = std::chrono::steady_clock::now();
    feed(v, skeleton_bytes, t0);
    for (uint32_t k = 1; k <= n; ++k) {
      if (skip(k)) continue;
      const float t = std::fmod(float(k) / 30.0f, 1.0f);
      auto bytes = frame(k, e, s, t, t);
      tamper(k, bytes);
      feed(v, bytes, t0 + k * std::chrono::microseconds(33333));
    }
    return v.finish(n - 2);
  }

  static void feed(StreamVerifier& v, const std::vector<std::byte>& bytes, std::chrono::steady_clock::time_point at) {
    auto m = proto::split_message(bytes);
    ASSERT_TRUE(m);
    v.on_message({m->header.type, m->body}, at);
  }
};

bool has_failure(const VerifyReport& r, const std::string& what) {
  for (const auto& f : r.failures)
    if (f.find(what) != std::string::npos) return true;
  return false;
}

}  // namespace

TEST(Verify, CorrectStreamPassesInEveryEncoding) {
  FakeStream fs;
  for (auto [e, s] : {std::pair{proto::Encoding::kTrsQ, proto::Space::kLocal}, {proto::Encoding::kTrsF32, proto::Space::kLocal},
                      {proto::Encoding::kMat43F32, proto::Space::kPalette}, {proto::Encoding::kMat43F32, proto::Space::kModel},
                      {proto::Encoding::kMat43F32, proto::Space::kLocal}}) {
    const VerifyReport r = fs.run(40, e, s, [](uint32_t, std::vector<std::byte>&) {});
    EXPECT_TRUE(r.passed) << proto::to_string(e) << " " << proto::to_string(s) << "\n" << r.to_text();
    ASSERT_EQ(r.avatars.size(), 1u);
    EXPECT_TRUE(r.avatars[0].compared);
    EXPECT_EQ(r.avatars[0].gaps, 0);
  }
}

TEST(Verify, InjectedGapFails) {
  FakeStream fs;
  const VerifyReport r = fs.run(40, proto::Encoding::kTrsQ, proto::Space::kLocal, [](uint32_t, std::vector<std::byte>&) {},
                                [](uint32_t k) { return k == 20; });
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "1 missing frames")) << r.to_text();
}

TEST(Verify, InjectedNaNFails) {
  FakeStream fs;
  const VerifyReport r = fs.run(40, proto::Encoding::kTrsF32, proto::Space::kLocal, [](uint32_t k, std::vector<std::byte>& b) {
    if (k != 10) return;
    const float nan = NAN;  // the first node's translation x
    std::memcpy(b.data() + proto::kHeaderBytes + proto::kPoseHeaderBytes, &nan, 4);
  });
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "NaN or infinite")) << r.to_text();
}

TEST(Verify, WrongPoseFails) {
  FakeStream fs;
  // Frame 15 claims one sample time but carries the pose 0.2 s later.
  StreamVerifier v(30, 1, {}, &*fs.reference);
  const auto t0 = std::chrono::steady_clock::now();
  FakeStream::feed(v, fs.skeleton_bytes, t0);
  for (uint32_t k = 1; k <= 30; ++k) {
    const float t = float(k) / 30.0f;
    FakeStream::feed(v, fs.frame(k, proto::Encoding::kTrsQ, proto::Space::kLocal, std::fmod(t, 1.0f), std::fmod(t + (k == 15 ? 0.2f : 0.0f), 1.0f)),
                     t0 + k * std::chrono::microseconds(33333));
  }
  const VerifyReport r = v.finish(30);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "rotation differs from the file")) << r.to_text();
}

TEST(Verify, BlendedFramesAreCheckedButNotComparedWithTheFile) {
  // Frames 10..20 are flagged blended (PROTOCOL.md §6) and carry a pose that
  // their clip and sample time do not give: counted, not compared, passing.
  FakeStream fs;
  auto run = [&](uint16_t flags, bool nan) {
    StreamVerifier v(30, 1, {}, &*fs.reference);
    const auto t0 = std::chrono::steady_clock::now();
    FakeStream::feed(v, fs.skeleton_bytes, t0);
    for (uint32_t k = 1; k <= 30; ++k) {
      const float t = float(k) / 30.0f;
      const bool blended = k >= 10 && k <= 20;
      auto b = fs.frame(k, proto::Encoding::kTrsF32, proto::Space::kLocal, std::fmod(t, 1.0f), std::fmod(t + (blended ? 0.2f : 0.0f), 1.0f));
      if (blended) b[proto::kHeaderBytes + 26] = std::byte(flags & 0xFF);
      if (blended && nan && k == 15) {
        const float x = NAN;
        std::memcpy(b.data() + proto::kHeaderBytes + proto::kPoseHeaderBytes, &x, 4);
      }
      FakeStream::feed(v, b, t0 + k * std::chrono::microseconds(33333));
    }
    return v.finish(20);
  };
  VerifyReport r = run(proto::kPoseFlagBlended, false);
  EXPECT_TRUE(r.passed) << r.to_text();
  EXPECT_EQ(r.avatars[0].blended_frames, 11u);
  EXPECT_TRUE(r.avatars[0].compared);  // the unflagged frames still were
  EXPECT_EQ(r.to_json()["avatars"][0]["blended_frames"], 11);
  // Every other check still applies to a blended frame.
  r = run(proto::kPoseFlagBlended, true);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "NaN or infinite")) << r.to_text();
  // A reserved flag bit is a protocol error, not a blend.
  r = run(4, false);
  EXPECT_FALSE(r.passed) << r.to_text();
  // Unflagged, the same poses fail the comparison: the flag is what exempts them.
  r = run(0, false);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "rotation differs from the file")) << r.to_text();
}

TEST(Verify, TooFewFramesAndLateArrivalsFail) {
  FakeStream fs;
  StreamVerifier v(30, 1, {}, nullptr);
  const auto t0 = std::chrono::steady_clock::now();
  FakeStream::feed(v, fs.skeleton_bytes, t0);
  for (uint32_t k = 1; k <= 10; ++k)  // arrivals 100 ms apart at a 30 Hz tick: jitter 67 ms each
    FakeStream::feed(v, fs.frame(k, proto::Encoding::kTrsQ, proto::Space::kLocal, 0, 0), t0 + k * 100ms);
  const VerifyReport r = v.finish(60);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "10 of 60 frames")) << r.to_text();
  EXPECT_TRUE(has_failure(r, "arrival jitter mean")) << r.to_text();
}

TEST(Verify, NonFiniteComesFromTheDecodersError) {
  // A NaN is refused by the frame decoder with ProtoError::kNonFinite; the
  // verifier counts it as non-finite. A frame refused for another reason (cut
  // short by a byte: kTruncated) counts as a decode error instead.
  FakeStream fs;
  auto nan_frame = fs.frame(2, proto::Encoding::kTrsF32, proto::Space::kLocal, 0, 0);
  const float nan = NAN;  // the first node's translation x
  std::memcpy(nan_frame.data() + proto::kHeaderBytes + proto::kPoseHeaderBytes, &nan, 4);
  const auto nan_body = std::span<const std::byte>(nan_frame).subspan(proto::kHeaderBytes);
  const auto good = fs.frame(3, proto::Encoding::kTrsF32, proto::Space::kLocal, 0, 0);
  const auto cut_body = std::span<const std::byte>(good).subspan(proto::kHeaderBytes, good.size() - proto::kHeaderBytes - 1);

  StreamDecoder dec;
  auto sk = proto::split_message(fs.skeleton_bytes);
  ASSERT_TRUE(dec.handle({sk->header.type, sk->body}));
  auto refused = dec.handle({proto::MessageType::kPose, nan_body});
  ASSERT_FALSE(refused);
  EXPECT_EQ(refused.error().code, ClientErrorCode::kProtocol);
  EXPECT_EQ(refused.error().proto, proto::ProtoError::kNonFinite);
  auto cut = dec.handle({proto::MessageType::kPose, cut_body});
  ASSERT_FALSE(cut);
  EXPECT_EQ(cut.error().proto, proto::ProtoError::kTruncated);

  StreamVerifier v(30, 1, {}, nullptr);
  const auto t0 = std::chrono::steady_clock::now();
  FakeStream::feed(v, fs.skeleton_bytes, t0);
  v.on_message({proto::MessageType::kPose, nan_body}, t0 + 33ms);
  v.on_message({proto::MessageType::kPose, cut_body}, t0 + 66ms);
  const VerifyReport r = v.finish(0);
  ASSERT_EQ(r.avatars.size(), 1u);
  EXPECT_EQ(r.avatars[0].non_finite, 1u);
  EXPECT_EQ(r.avatars[0].decode_errors, 1u);
  EXPECT_FALSE(r.passed);
}

TEST(Verify, AReconnectStartsANewEpochWithoutGaps) {
  // 20 frames from one server (sequence and tick 1000..1019), then 20 from a
  // restarted one that counts from its own start (3..22), 2 s later. Across
  // begin_epoch that is no gap, no frame out of order, no skipped tick and no
  // jitter; the frames add up and the reconnect is counted.
  auto stream = [](FakeStream& fs, bool new_epoch) {
    StreamVerifier v(30, 1, {}, &*fs.reference);
    const auto t0 = std::chrono::steady_clock::now();
    FakeStream::feed(v, fs.skeleton_bytes, t0);
    fs.sequence_base = 999;
    fs.tick_base = 999;
    for (uint32_t k = 1; k <= 40; ++k) {
      if (k == 21) {
        if (new_epoch) v.begin_epoch();
        fs.sequence_base = uint32_t(3 - 21);  // wraps: frame 21 is sequence 3
        fs.tick_base = uint64_t(3 - 21);
        FakeStream::feed(v, fs.skeleton_bytes, t0 + k * 33333us);  // described again after the resubscribe
      }
      const float t = std::fmod(float(k) / 30.0f, 1.0f);
      FakeStream::feed(v, fs.frame(k, proto::Encoding::kTrsQ, proto::Space::kLocal, t, t), t0 + k * 33333us + (k > 20 ? 2s : 0s));
    }
    return v.finish(40);
  };
  FakeStream fs;
  const VerifyReport r = stream(fs, true);
  EXPECT_TRUE(r.passed) << r.to_text();
  EXPECT_EQ(r.reconnects, 1u);
  ASSERT_EQ(r.avatars.size(), 1u);
  EXPECT_EQ(r.avatars[0].frames, 40u);
  EXPECT_EQ(r.avatars[0].gaps, 0);
  EXPECT_EQ(r.avatars[0].tick_skips, 0);
  EXPECT_EQ(r.avatars[0].backwards, 0);
  EXPECT_TRUE(r.avatars[0].compared);
  EXPECT_EQ(r.to_json()["reconnects"], 1);

  // The same stream without the epoch break is a failure (the check is real).
  FakeStream plain;
  const VerifyReport broken = stream(plain, false);
  EXPECT_FALSE(broken.passed) << broken.to_text();
  EXPECT_EQ(broken.reconnects, 0u);
}

TEST(Decompose, Mat43LocalFramesDecodeToKnownTrs) {
  // Known local transforms, including half turns (non-positive trace: every branch).
  FakeStream fs;
  std::vector<anim::Transform> locals(fs.layout.node_count);
  const anim::Quat half_x = anim::quat_from_axis_angle({1, 0, 0}, anim::kPi);
  const anim::Quat half_y = anim::quat_from_axis_angle({0, 1, 0}, anim::kPi);
  const anim::Quat half_z = anim::quat_from_axis_angle({0, 0, 1}, anim::kPi);
  locals[1] = {{0.5f, 1, -2}, half_x, {2, 2, 2}};
  locals[2] = {{0, 0, 0}, half_y, {1, 0.5f, 3}};
  locals[3] = {{1, 2, 3}, half_z, {1, 1, 1}};
  std::vector<std::byte> buf(proto::max_pose_bytes(fs.layout, proto::Encoding::kMat43F32));
  buf.resize(*proto::encode_pose(fs.layout, {.encoding = proto::Encoding::kMat43F32, .space = proto::Space::kLocal}, {locals, {}}, buf));
  StreamDecoder dec;
  auto sk = proto::split_message(fs.skeleton_bytes);
  ASSERT_TRUE(dec.handle({sk->header.type, sk->body}));
  auto m = proto::split_message(buf);
  auto f = dec.handle({m->header.type, m->body});
  ASSERT_TRUE(f && *f);
  const auto& back = (*f)->avatar->locals;
  for (int i = 1; i <= 3; ++i) {
    EXPECT_LT(anim::angle_between(back[i].rotation, locals[i].rotation), 1e-5f) << i;
    EXPECT_NEAR(back[i].scale.x, locals[i].scale.x, 1e-5f) << i;
    EXPECT_NEAR(back[i].scale.y, locals[i].scale.y, 1e-5f) << i;
    EXPECT_NEAR(back[i].scale.z, locals[i].scale.z, 1e-5f) << i;
    EXPECT_NEAR(back[i].translation.z, locals[i].translation.z, 1e-6f) << i;
  }
}

// Root-moved frames (PROTOCOL.md §6 flags bit 1) of walk_forward (clip 2,
// z = 1.2 t at the hips): the in-place pose compares with the clip made in
// place, the world z walking on at 1.2 m/s passes; a world that snaps back
// 1.2 m at the loop wrap fails, and so does a pose that is not in place.
TEST(Verify, RootMovedFramesAreInPlaceAndTheirWorldIsContinuous) {
  FakeStream fs;
  const int hips = anim::root_motion_node(fs.reference->skeleton());
  ASSERT_GE(hips, 0);
  auto run = [&](bool snap_back, bool in_place) {
    StreamVerifier v(30, 1, {}, &*fs.reference);
    const auto t0 = std::chrono::steady_clock::now();
    FakeStream::feed(v, fs.skeleton_bytes, t0);
    for (uint32_t k = 1; k <= 45; ++k) {  // 1.5 s: one wrap at k = 30
      const double unwrapped = k / 30.0;
      const float t = anim::wrap_time(unwrapped, 1.0, anim::WrapMode::kLoop);
      std::vector<anim::Transform> locals = fs.reference->sample(2, t).locals;
      // The hips' horizontal translation removed; walk_forward's hips yaw
      // (5 sin(2 pi t) degrees about Y) removed from their rotation.
      if (in_place) {
        locals[std::size_t(hips)].translation.x = locals[std::size_t(hips)].translation.z = 0;
        const float yaw = float(5 * std::sin(2 * 3.14159265358979 * t) * 3.14159265358979 / 180);
        locals[std::size_t(hips)].rotation = anim::normalize(
            anim::multiply(anim::quat_from_axis_angle({0, 1, 0}, -yaw), locals[std::size_t(hips)].rotation));
      }
      const float z = float(anim::kDemoStrideSpeed * (snap_back ? double(t) : unwrapped));
      const proto::PoseHeader h{.avatar_id = 0, .sequence = k, .tick = k, .clip = 2, .encoding = proto::Encoding::kTrsF32,
                                .space = proto::Space::kLocal, .sample_time = t, .flags = proto::kPoseFlagRootMoved,
                                .world = {{0, 0, z}, 0}};
      std::vector<std::byte> buf(proto::max_pose_bytes(fs.layout, h.encoding));
      buf.resize(*proto::encode_pose(fs.layout, h, {locals, {}}, buf));
      FakeStream::feed(v, buf, t0 + k * std::chrono::microseconds(33333));
    }
    return v.finish(45);
  };
  VerifyReport r = run(false, true);
  EXPECT_TRUE(r.passed) << r.to_text();
  EXPECT_EQ(r.avatars[0].root_moved_frames, 45u);
  EXPECT_EQ(r.avatars[0].checked, 45u);
  EXPECT_NEAR(r.avatars[0].max_world_speed_mps, anim::kDemoStrideSpeed, 1e-3);
  EXPECT_EQ(r.to_json()["avatars"][0]["world_jumps"], 0);
  r = run(true, true);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "world position jumped 1 times")) << r.to_text();
  r = run(false, false);
  EXPECT_FALSE(r.passed);
  EXPECT_TRUE(has_failure(r, "translation differs from the file")) << r.to_text();
}

// Blended frames after a tick the server skipped: the server moves its mixer
// by the ticks since the last update in one step (PROTOCOL.md §4 "Mixer
// state"), which a ramping rate makes differ from one step per tick, so the
// local blend must step the same way. A ramp from 0.5 to 2 over 0.05 s, the
// state recorded at tick 3, frames at ticks 3, 6 (4 and 5 skipped) and 7 of
// consecutive sequences. (The verifier stepped per tick, and frame 6 failed
// with the rotation off by degrees.)
TEST(Verify, BlendedFramesAfterASkippedTickStepAsTheServer) {
  FakeStream fs;
  constexpr double kTick = 1.0 / 30;
  anim::MixerState state;
  state.slot_count = 1;
  state.slots[0] = {.clip_index = 0, .time = 0.2, .from = 1, .to = 1};
  state.rate = 0.5, state.rate_target = 2, state.rate_step_per_s = 30;
  const anim::Skeleton& sk = fs.reference->skeleton();
  anim::Mixer server(sk.node_count(), sk.rest_pose);
  const anim::MixerLayer layer{.clip = &fs.reference->clip(0, false)};
  ASSERT_TRUE(server.restore(state, {&layer, 1}));
  anim::MixerScratch scratch(sk.node_count());
  std::vector<anim::Transform> locals(sk.node_count());
  StreamVerifier v(30, 1, {}, &*fs.reference);
  const auto t0 = std::chrono::steady_clock::now();
  FakeStream::feed(v, fs.skeleton_bytes, t0);
  uint64_t at = 3;
  uint32_t sequence = 1;
  for (const uint64_t tick : {3, 6, 7}) {
    if (tick > at) server.advance(double(tick - at) * kTick);  // one step, as AvatarSim::update
    at = tick;
    ASSERT_TRUE(server.evaluate(locals, scratch));
    std::vector<std::byte> buf(proto::max_pose_bytes(fs.layout, proto::Encoding::kTrsF32));
    const proto::PoseHeader h{.avatar_id = 0, .sequence = sequence++, .tick = tick, .clip = 0, .encoding = proto::Encoding::kTrsF32,
                              .space = proto::Space::kLocal, .sample_time = 0, .flags = proto::kPoseFlagBlended};
    buf.resize(*proto::encode_pose(fs.layout, h, {locals, {}}, buf));
    FakeStream::feed(v, buf, t0 + std::chrono::microseconds(33333 * tick));
  }
  const nlohmann::json slot = {{"clip", 0u}, {"additive", false}, {"mask", nullptr}, {"time", 0.2}, {"from", 1}, {"to", 1},
                               {"fade_elapsed", 0}, {"fade_duration", 0}};  // `state` above, as the server writes it
  const nlohmann::json record = {{"generation", 1u}, {"tick", 3u}, {"rate", 0.5}, {"rate_target", 2}, {"rate_step_per_s", 30},
                                 {"paused", false}, {"wrap", "loop"}, {"slots", {slot}}};
  nlohmann::json avatar = nlohmann::json::object();
  avatar["id"] = 0u;
  avatar["history"] = nlohmann::json::array({record});
  nlohmann::json reply = nlohmann::json::object();
  reply["type"] = "state";
  reply["tick_seconds"] = kTick;
  reply["avatars"] = nlohmann::json::array({avatar});
  v.check_blended(reply);
  const VerifyReport r = v.finish(3);
  ASSERT_EQ(r.avatars.size(), 1u);
  EXPECT_EQ(r.avatars[0].blended_checked, 3u) << r.to_text();
  EXPECT_EQ(r.avatars[0].blended_unverified, 0u);
  EXPECT_LT(r.avatars[0].max_rotation_deg, 1e-3) << r.to_text();
}
