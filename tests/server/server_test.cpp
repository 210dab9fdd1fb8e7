// posecast-server in-process on 127.0.0.1 port 0: cadence and sequence,
// agreement with sampling the same glTF locally in every encoding, set-clip /
// pause, a client that never reads, malformed input, graceful shutdown.
// Every test is bounded in time and stops by itself.
#include <sys/socket.h>

#include <chrono>
#include <cstring>
#include <cmath>
#include <filesystem>
#include <fstream>
#include <thread>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/pose.h"
#include "anim/rig_document.h"
#include "anim/root_motion.h"
#include "client/connection.h"
#include "client/local_reference.h"
#include "client/stream_verifier.h"
#include "client/stream_decoder.h"
#include "proto/framing.h"
#include "server/control_handler.h"
#include "server/server_app.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace std::chrono_literals;
using client::Connection;
using client::StreamDecoder;
using test::TestServer;

namespace {

std::unique_ptr<Connection> connect(uint16_t port) {
  auto c = std::make_unique<Connection>();
  EXPECT_TRUE(c->connect("127.0.0.1", port, 2000ms));
  auto w = c->handshake("test", 2000ms);
  EXPECT_TRUE(w) << (w ? std::string() : w.error().message);
  return c;
}

proto::ControlRequest subscribe(proto::Encoding e, proto::Space s, std::vector<std::string> avatars = {}, uint32_t divisor = 1) {
  proto::ControlRequest r;
  r.type = proto::RequestType::kSubscribe;
  r.avatars = avatars.empty() ? proto::AvatarSelector{true, {}} : proto::AvatarSelector{false, avatars};
  r.encoding = e;
  r.space = s;
  r.rate_divisor = divisor;
  return r;
}

struct Received {
  std::map<uint32_t, std::vector<proto::PoseHeader>> frames;
  std::map<uint32_t, std::vector<std::chrono::steady_clock::time_point>> arrivals;
};

// Reads until every avatar in `ids` has `n` frames or the deadline passes;
// `on_frame` sees each decoded frame.
template <typename F>
Received collect(Connection& c, StreamDecoder& dec, std::size_t avatars, std::size_t n, std::chrono::milliseconds limit, F on_frame) {
  Received r;
  const auto deadline = std::chrono::steady_clock::now() + limit;
  while (std::chrono::steady_clock::now() < deadline) {
    auto m = c.read(200ms);
    if (!m) {
      if (m.error().code == client::ClientErrorCode::kTimeout) continue;
      ADD_FAILURE() << m.error();
      break;
    }
    auto f = dec.handle(*m);
    EXPECT_TRUE(f) << (f ? std::string() : f.error().message);
    if (!f || !*f) continue;
    r.frames[(*f)->header.avatar_id].push_back((*f)->header);
    r.arrivals[(*f)->header.avatar_id].push_back(std::chrono::steady_clock::now());
    on_frame(**f);
    bool done = r.frames.size() >= avatars;
    for (const auto& [id, v] : r.frames) done &= v.size() >= n;
    if (done) break;
  }
  return r;
}

Received collect(Connection& c, StreamDecoder& dec, std::size_t avatars, std::size_t n, std::chrono::milliseconds limit) {
  return collect(c, dec, avatars, n, limit, [](const client::DecodedFrame&) {});
}

// A request without arguments and its reply; the frames before it go through `dec`.
nlohmann::json request_reply(Connection& c, StreamDecoder& dec, proto::RequestType type, const char* reply) {
  proto::ControlRequest r;
  r.type = type;
  EXPECT_TRUE(c.send_request(r));
  auto j = c.await_reply(reply, 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  EXPECT_TRUE(j) << j.error();
  return j ? *j : nlohmann::json();
}

// Every one of `avatars` streams got at least `n` frames, its sequence
// rising (gaps allowed: a slow client's frames are replaced).
void expect_whole_streams(const Received& r, std::size_t avatars, std::size_t n) {
  ASSERT_EQ(r.frames.size(), avatars);
  for (const auto& [id, frames] : r.frames) {
    ASSERT_GE(frames.size(), n) << "avatar " << id;
    for (std::size_t i = 1; i < frames.size(); ++i) EXPECT_GT(frames[i].sequence, frames[i - 1].sequence) << "avatar " << id;
  }
}

const anim::GltfAsset& demo_asset() {
  static const anim::GltfAsset a = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  return a;
}

}  // namespace

TEST(Server, SixtyFramesPerAvatarAtTheTickCadence) {
  TestServer s(3, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  StreamDecoder dec;
  const Received r = collect(*c, dec, 3, 70, 5000ms);
  ASSERT_EQ(r.frames.size(), 3u);
  // The deadlines the server skipped (overruns on a busy machine) so far.
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(c->send_request(stats));
  const auto st = c->await_reply("stats", 5000ms, [](const client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  const uint64_t server_skipped = (*st)["skipped_ticks"].get<uint64_t>();
  EXPECT_LE(server_skipped, (*st)["ticks"].get<uint64_t>() / 10);  // a busy VM skips one now and then
  for (const auto& [id, frames] : r.frames) {
    ASSERT_GE(frames.size(), 60u) << "avatar " << id;
    uint64_t skipped = 0;
    for (std::size_t i = 1; i < frames.size(); ++i) {
      EXPECT_EQ(frames[i].sequence, frames[i - 1].sequence + 1) << "avatar " << id << " frame " << i;
      ASSERT_GT(frames[i].tick, frames[i - 1].tick) << "avatar " << id << " frame " << i;
      skipped += frames[i].tick - frames[i - 1].tick - 1;
    }
    // A tick the server skipped shows as a tick gap, never as a sequence gap,
    // and every tick gap is a deadline the server counted as skipped.
    EXPECT_LE(skipped, server_skipped) << "avatar " << id;
    // Functional check of the rate: mean inter-arrival within 10 % of the period.
    const auto& t = r.arrivals.at(id);
    // No drift: tick numbers follow wall time (absolute deadlines), within two ticks over the run.
    const double elapsed_ticks = std::chrono::duration<double>(t.back() - t.front()).count() * 60;
    EXPECT_NEAR(double(frames.back().tick - frames.front().tick), elapsed_ticks, 2.0) << "avatar " << id;
    const double mean = std::chrono::duration<double>(t.back() - t[10]).count() / double(t.size() - 11);
    EXPECT_NEAR(mean, 1.0 / 60, 0.1 / 60) << "avatar " << id;
  }
}

TEST(Server, FramesAgreeWithLocalSamplingInEveryEncoding) {
  TestServer s(2, 60);
  const anim::SkinAsset& skin = demo_asset().skins[0];
  anim::SkeletonPose ref(skin.skeleton);
  const struct { proto::Encoding e; proto::Space sp; } combos[] = {
      {proto::Encoding::kTrsQ, proto::Space::kLocal}, {proto::Encoding::kTrsF32, proto::Space::kLocal},
      {proto::Encoding::kMat43F32, proto::Space::kPalette}, {proto::Encoding::kMat43F32, proto::Space::kModel},
      {proto::Encoding::kMat43F32, proto::Space::kLocal}};
  for (const auto& combo : combos) {
    auto c = connect(s.port);
    ASSERT_TRUE(c->send_request(subscribe(combo.e, combo.sp, {"demo-1"})));
    StreamDecoder dec;
    float worst_rot = 0, worst_mat = 0;
    const Received r = collect(*c, dec, 1, 20, 3000ms, [&](const client::DecodedFrame& f) {
      anim::update_pose(skin.skeleton, skin.clips[f.header.clip], f.header.sample_time, ref);
      if (f.header.space == proto::Space::kLocal && f.header.encoding != proto::Encoding::kMat43F32) {
        for (std::size_t i = 0; i < ref.locals.size(); ++i)
          worst_rot = std::max(worst_rot, anim::angle_between(f.avatar->locals[i].rotation, ref.locals[i].rotation));
      }
      for (std::size_t j = 0; j < skin.skeleton.joint_count(); ++j)
        for (int k = 0; k < 12; ++k)
          worst_mat = std::max(worst_mat, std::fabs(f.avatar->palette[j].m[k] - ref.palette[j].m[k]));
    });
    ASSERT_GE(r.frames.size(), 1u) << proto::to_string(combo.e);
    EXPECT_GE(r.frames.begin()->second.size(), 20u);
    const bool quantized = combo.e == proto::Encoding::kTrsQ;
    EXPECT_LE(worst_rot * 180 / anim::kPi, quantized ? 0.009f : 1e-4f) << proto::to_string(combo.e);
    // TRS_Q: 0.009 deg over a ~0.9 m chain gives well under 1 mm.
    EXPECT_LE(worst_mat, quantized ? 1e-3f : 1e-5f) << proto::to_string(combo.e) << " " << proto::to_string(combo.sp);
  }
}

TEST(Server, SetClipPauseAndDivisorTakeEffect) {
  TestServer s(1, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal, {"demo-0"}, 2)));
  StreamDecoder dec;
  Received r = collect(*c, dec, 1, 5, 2000ms);
  ASSERT_GE(r.frames[0].size(), 5u);
  // Divisor 2: steps of 2 (CONVENTIONS.md 8); under load the I/O thread may
  // pass over a frame for a newer one, a step of 4, never an odd one.
  for (std::size_t i = 1; i < r.frames[0].size(); ++i) {
    const uint32_t step = r.frames[0][i].sequence - r.frames[0][i - 1].sequence;
    EXPECT_TRUE(step > 0 && step % 2 == 0) << step;
  }
  EXPECT_EQ(r.frames[0].back().clip, 0);

  proto::ControlRequest set;
  set.type = proto::RequestType::kSet;
  set.avatar = "demo-0";
  set.clip = "wave";
  set.paused = true;
  set.seek = 0.75;
  ASSERT_TRUE(c->send_request(set));
  auto ok = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  // Skip frames that were in flight before the command applied.
  r = collect(*c, dec, 1, 12, 2000ms);
  ASSERT_GE(r.frames[0].size(), 12u);
  for (std::size_t i = 4; i < r.frames[0].size(); ++i) {
    EXPECT_EQ(r.frames[0][i].clip, 1);
    EXPECT_FLOAT_EQ(r.frames[0][i].sample_time, 0.75f);  // paused at the seek time
  }
  set = {};
  set.type = proto::RequestType::kSet;
  set.avatar = "demo-0";
  set.clip = "no-such-clip";
  ASSERT_TRUE(c->send_request(set));
  auto err = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_FALSE(err);
  EXPECT_EQ(err.error().server_code, "unknown_clip");
}

// A crossfade on the wire (issue 13): unflagged walk frames, then a run of
// frames flagged blended whose dominant clip turns from walk to wave, then
// unflagged wave frames that sampling the wave alone reproduces.
TEST(Server, CrossfadeFramesAreFlaggedBlendedUntilTheFadeEnds) {
  TestServer s(1, 60);
  const anim::SkinAsset& skin = demo_asset().skins[0];
  anim::SkeletonPose ref(skin.skeleton);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsF32, proto::Space::kLocal, {"demo-0"})));
  StreamDecoder dec;
  Received r = collect(*c, dec, 1, 3, 2000ms);
  ASSERT_GE(r.frames[0].size(), 3u);
  for (const auto& h : r.frames[0]) EXPECT_EQ(h.flags, 0);
  auto set = proto::parse_request(R"({"type":"set","avatar":"demo-0","clip":"wave","fade":0.5})");
  ASSERT_TRUE(set);
  ASSERT_TRUE(c->send_request(*set));
  auto ok = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  float worst_rot = 0;
  r = collect(*c, dec, 1, 90, 4000ms, [&](const client::DecodedFrame& f) {
    if (f.header.flags != 0) return;
    anim::update_pose(skin.skeleton, skin.clips[f.header.clip], f.header.sample_time, ref);
    for (std::size_t i = 0; i < ref.locals.size(); ++i)
      worst_rot = std::max(worst_rot, anim::angle_between(f.avatar->locals[i].rotation, ref.locals[i].rotation));
  });
  const auto& frames = r.frames[0];
  ASSERT_GE(frames.size(), 90u);
  // Phases in order: walk (frames in flight), blended, wave; never back.
  int phase = 0;
  std::size_t blended = 0;
  for (const auto& h : frames) {
    const int p = h.flags == proto::kPoseFlagBlended ? 1 : h.clip == 1 ? 2 : 0;
    ASSERT_TRUE(h.flags == 0 || h.flags == proto::kPoseFlagBlended);
    EXPECT_GE(p, phase) << "sequence " << h.sequence;
    phase = std::max(phase, p);
    blended += p == 1;
  }
  EXPECT_EQ(phase, 2);
  EXPECT_GE(blended, 1u);
  EXPECT_LE(blended, 31u);  // 0.5 s at 60 Hz: the fade's ticks (fewer if the server skipped some)
  EXPECT_EQ(frames.back().clip, 1);
  EXPECT_LE(worst_rot * 180 / anim::kPi, 1e-4f) << "an unflagged frame is its clip at its sample time";
}

// A crossfade into walk + wave on the upper body (the demo's built-in mask),
// TRS_Q frames replayed through two StreamVerifiers against the file: with
// the server's `state` reply every blended frame is compared with the local
// blend and passes within TRS_Q's bound; with one slot's clock moved by
// 0.2 s, the same frames fail. Bounded: about 2 s.
TEST(Server, BlendedFramesMatchTheLocalBlendOfTheReportedStateAndAWrongStateFails) {
  TestServer s(1, 60);
  const std::string path = (std::filesystem::path(::testing::TempDir()) / "blend_state_demo.glb").string();
  {
    const std::vector<uint8_t> glb = anim::write_glb(anim::make_demo_humanoid());
    std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(glb.data()), std::streamsize(glb.size()));
  }
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal, {"demo-0"})));
  std::vector<std::pair<proto::MessageType, std::vector<std::byte>>> messages;  // copies: a Message lives until the next read
  const auto deadline = std::chrono::steady_clock::now() + 4s;
  std::size_t poses = 0;
  auto read_until = [&](std::size_t n) {
    while (poses < n && std::chrono::steady_clock::now() < deadline) {
      auto m = c->read(200ms);
      if (!m) continue;
      poses += m->type == proto::MessageType::kPose;
      messages.emplace_back(m->type, std::vector<std::byte>(m->body.begin(), m->body.end()));
    }
  };
  read_until(3);  // walk alone first: the set is a change after the first recorded state
  auto set = proto::parse_request(
      R"({"type":"set","avatar":"demo-0","fade":0.4,"layers":[{"clip":"walk","weight":1},{"clip":"wave","weight":1,"mask":"upper_body"}]})");
  ASSERT_TRUE(set);
  ASSERT_TRUE(c->send_request(*set));
  read_until(63);  // 1 s more: the fade and the masked layers after it
  proto::ControlRequest state;
  state.type = proto::RequestType::kState;
  state.avatars = {false, {"demo-0"}};
  ASSERT_TRUE(c->send_request(state));
  auto reply = c->await_reply("state", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(reply) << reply.error();
  const auto& history = (*reply)["avatars"][0]["history"];
  ASSERT_GE(history.size(), 2u);  // the first tick's state and the set's
  EXPECT_EQ(history.back()["slots"].size(), 3u) << history.back().dump();  // walk fading out, walk and wave fading in

  auto verify = [&](const nlohmann::json& r) {
    auto ref = client::LocalReference::load(path);
    EXPECT_TRUE(ref) << ref.error();
    client::StreamVerifier v(60, 1, {.max_gaps = 100, .max_tick_skips = 100, .max_jitter_mean_ms = 1e3, .max_jitter_p99_ms = 1e3},
                             &*ref);
    for (const auto& [type, body] : messages) v.on_message({type, body}, std::chrono::steady_clock::now());
    v.check_blended(r);
    return v.finish(1);
  };
  client::VerifyReport good = verify(*reply);
  ASSERT_EQ(good.avatars.size(), 1u);
  const client::AvatarReport& a = good.avatars[0];
  EXPECT_TRUE(good.passed) << good.to_text();
  EXPECT_GT(a.blended_frames, 30u);  // the set lands within a few ticks; every frame after it is blended
  EXPECT_GE(a.checked, 3u);          // the walk before it, by sampling
  EXPECT_EQ(a.blended_checked, a.blended_frames);
  EXPECT_EQ(a.blended_unverified, 0u);
  EXPECT_LE(a.max_rotation_deg, 0.01);

  nlohmann::json wrong = *reply;
  wrong["avatars"][0]["history"].back()["slots"].back()["time"] =
      wrong["avatars"][0]["history"].back()["slots"].back()["time"].get<double>() + 0.2;
  const client::VerifyReport bad = verify(wrong);
  EXPECT_FALSE(bad.passed);
  EXPECT_NE(bad.to_text().find("rotation differs from the file"), std::string::npos) << bad.to_text();
}

// Root motion on the wire (issue 13 item 3): `set` walk_forward with
// root_motion apply. Every frame after it is flagged root moved, its pose in
// place (the hips' horizontal translation removed), and its world z advances
// at the clip's stride speed: the demo's walk_forward keys z = 1.2 t exactly
// (anim/demo_avatar.cpp), so between two frames dz = 1.2 m/s x the ticks
// between them x 1/60 s, across loop wraps (the clip lasts 1 s; 100 frames
// cover more than one) without ever going back. The tolerance is the f32
// rounding of the keys and of the world z on the wire (< 1e-6 m at z < 4 m).
TEST(Server, RootMotionApplyWalksAcrossTheFloorAtStrideSpeed) {
  TestServer s(1, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsF32, proto::Space::kLocal, {"demo-0"})));
  auto set = proto::parse_request(R"({"type":"set","avatar":"demo-0","clip":"walk_forward","root_motion":"apply"})");
  ASSERT_TRUE(set);
  ASSERT_TRUE(c->send_request(*set));
  StreamDecoder dec;
  const int hips = anim::root_motion_node(demo_asset().skins[0].skeleton);
  ASSERT_GE(hips, 0);
  struct Moved { proto::PoseHeader h; anim::Vec3 hips; };
  std::vector<Moved> moved;
  const auto deadline = std::chrono::steady_clock::now() + 6s;
  while (moved.size() < 100 && std::chrono::steady_clock::now() < deadline) {
    auto m = c->read(200ms);
    if (!m) continue;
    auto f = dec.handle(*m);
    ASSERT_TRUE(f) << f.error().message;
    if (!*f || !(*f)->header.root_moved()) continue;
    moved.push_back({(*f)->header, (*f)->avatar->locals[std::size_t(hips)].translation});
  }
  ASSERT_GE(moved.size(), 100u);
  constexpr double kSpeed = anim::kDemoStrideSpeed, kTick = 1.0 / 60;
  bool wrapped = false;
  for (std::size_t i = 0; i < moved.size(); ++i) {
    const proto::PoseHeader& h = moved[i].h;
    EXPECT_EQ(h.clip, 2) << i;  // walk_forward, alone: not blended
    EXPECT_EQ(h.flags, proto::kPoseFlagRootMoved) << i;
    EXPECT_EQ(moved[i].hips.x, 0.0f) << i;  // in place
    EXPECT_EQ(moved[i].hips.z, 0.0f) << i;
    EXPECT_NEAR(moved[i].hips.y, 0.93f, 0.021f) << i;  // the walk's bob is kept
    if (i == 0) continue;
    const proto::PoseHeader& p = moved[i - 1].h;
    const double dz = double(h.world.translation.z) - double(p.world.translation.z);
    const double want = kSpeed * double(h.tick - p.tick) * kTick;
    EXPECT_NEAR(dz, want, 1e-5) << "frame " << i << " ticks " << p.tick << ".." << h.tick;
    EXPECT_GT(dz, 0) << i;
    wrapped |= h.sample_time < p.sample_time;
  }
  EXPECT_TRUE(wrapped) << "no loop wrap in " << moved.size() << " frames";
  // The clip started at 0 with the set, so z is 1.2 m/s times its unwrapped
  // time: a whole number of 1.2 m loops plus 1.2 x sample_time.
  const proto::PoseHeader& last = moved.back().h;
  const double loops = (last.world.translation.z - kSpeed * last.sample_time) / kSpeed;
  EXPECT_NEAR(loops, std::round(loops), 1e-4);
  EXPECT_GE(std::round(loops), 1.0);

  proto::ControlRequest list;
  list.type = proto::RequestType::kList;
  ASSERT_TRUE(c->send_request(list));
  auto avatars = c->await_reply("avatars", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(avatars) << avatars.error();
  EXPECT_EQ((*avatars)["avatars"][0]["root_motion"], "apply");
  EXPECT_GT((*avatars)["avatars"][0]["world"][2].get<double>(), kSpeed);
  auto bad = proto::parse_request(R"({"type":"set","avatar":"demo-0","root_motion":"on"})");
  EXPECT_FALSE(bad);
}

TEST(Server, ListAndStatsReplies) {
  TestServer s(2, 60);
  auto c = connect(s.port);
  proto::ControlRequest list;
  list.type = proto::RequestType::kList;
  ASSERT_TRUE(c->send_request(list));
  auto avatars = c->await_reply("avatars", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(avatars) << avatars.error();
  ASSERT_EQ((*avatars)["avatars"].size(), 2u);
  EXPECT_EQ((*avatars)["avatars"][1]["name"], "demo-1");
  EXPECT_EQ((*avatars)["avatars"][1]["clips"][0], "walk");
  std::this_thread::sleep_for(1200ms);  // one stats window
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(c->send_request(stats));
  auto st = c->await_reply("stats", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  for (const char* f : {"tick_us_p50", "tick_us_p99", "tick_us_max", "late_ticks", "skipped_ticks", "clients", "frames_per_s",
                        "bytes_per_s", "dropped_frames", "cpu_us_per_tick", "rss_bytes", "ticks", "avatars"})
    EXPECT_TRUE(st->contains(f)) << f;
  EXPECT_EQ((*st)["clients"], 1);
  EXPECT_EQ((*st)["tick_threads"], 1);  // ServerOptions' default
  EXPECT_EQ((*st)["tick_avatars_taken_over"], 0);  // one tick thread takes over from nobody
  EXPECT_GE((*st)["ticks"].get<int>(), 60);
  EXPECT_GT((*st)["rss_bytes"].get<double>(), 0);
}

TEST(Server, NeverReadingClientDoesNotDisturbOthersAndIsDisconnected) {
  server::SessionConfig cfg;
  cfg.limits.write_timeout = 1500ms;
  TestServer s(8, 60, cfg);
  // The stalled client: tiny receive buffer, MAT43 (largest frames), never reads.
  Connection stalled;
  stalled.set_receive_buffer(4096);
  ASSERT_TRUE(stalled.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(stalled.handshake("stalled", 2000ms));
  ASSERT_TRUE(stalled.send_request(subscribe(proto::Encoding::kMat43F32, proto::Space::kModel)));
  const uint64_t rss_before = server::resident_bytes();
  auto good = connect(s.port);
  ASSERT_TRUE(good->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal, {"demo-0"})));
  StreamDecoder dec;
  const Received r = collect(*good, dec, 1, 150, 5000ms);  // 2.5 s at 60 Hz: past the stall limit
  ASSERT_GE(r.frames.at(0).size(), 150u);
  for (std::size_t i = 1; i < r.frames.at(0).size(); ++i) EXPECT_EQ(r.frames.at(0)[i].sequence, r.frames.at(0)[i - 1].sequence + 1);
  const auto& t = r.arrivals.at(0);
  EXPECT_NEAR(std::chrono::duration<double>(t.back() - t[10]).count() / double(t.size() - 11), 1.0 / 60, 0.1 / 60);
  // The server's memory did not grow with the stalled client's backlog.
  EXPECT_LT(server::resident_bytes(), rss_before + (16u << 20));
  // And the stalled client was disconnected: draining its socket ends in EOF.
  bool closed = false;
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  while (std::chrono::steady_clock::now() < deadline) {
    auto m = stalled.read(500ms);
    if (!m && m.error().code != client::ClientErrorCode::kTimeout) { closed = true; break; }
  }
  EXPECT_TRUE(closed);
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(good->send_request(stats));
  auto st = good->await_reply("stats", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(st);
  EXPECT_EQ((*st)["clients"], 1);
}

// A client that stops reading fills the server's send buffer, so its writes
// go out in parts (TcpSession's non-blocking write takes what fits, async_write
// the rest): once it reads again, every message arrives whole and in order.
TEST(Server, AClientThatPausesReadingGetsWholeMessagesAfterPartialWrites) {
  TestServer s(8, 60);
  Connection c;
  c.set_receive_buffer(4096);
  ASSERT_TRUE(c.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(c.handshake("pausing", 2000ms));
  ASSERT_TRUE(c.send_request(subscribe(proto::Encoding::kMat43F32, proto::Space::kModel)));
  StreamDecoder dec;
  ASSERT_EQ(collect(c, dec, 8, 5, 5000ms).frames.size(), 8u);
  // 90 ticks of 8 MAT43 frames: several times the 256 KiB the kernel gives
  // the server's send buffer (kSendBufferBytes, doubled).
  std::this_thread::sleep_for(1500ms);
  const Received r = collect(c, dec, 8, 120, 10000ms);  // collect fails on any message that does not decode
  expect_whole_streams(r, 8, 120);
  const nlohmann::json stats = request_reply(c, dec, proto::RequestType::kStats, "stats");
  EXPECT_GT(stats["dropped_frames"].get<uint64_t>(), 0u) << "the pause never filled the send buffer";
  EXPECT_EQ(stats["clients"], 1) << "the paused client was kept";
}

// A batch of more buffers than one sendmsg takes (Asio passes at most 64):
// the fan-out's non-blocking write goes on from where the last one stopped.
TEST(Server, AClientOfMoreAvatarsThanOneGatheredWriteTakesGetsEveryStreamWhole) {
  TestServer s(80, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  StreamDecoder dec;
  const Received r = collect(*c, dec, 80, 30, 10000ms);  // collect fails on any message that does not decode
  expect_whole_streams(r, 80, 30);
}

TEST(Server, MalformedInputGetsAnErrorAndOthersCarryOn) {
  TestServer s(1, 60);
  auto good = connect(s.port);
  ASSERT_TRUE(good->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  auto expect_error_then_close = [&](std::vector<std::byte> bytes, const char* code, bool handshake) {
    Connection bad;
    ASSERT_TRUE(bad.connect("127.0.0.1", s.port, 2000ms));
    if (handshake) {
      ASSERT_TRUE(bad.handshake("bad", 2000ms));
    }
    ASSERT_TRUE(bad.send_raw(bytes));
    auto reply = bad.await_reply("never", 3000ms, [](const client::Message&) {});
    ASSERT_FALSE(reply);
    EXPECT_NE(reply.error().message.find(code), std::string::npos) << reply.error();
    auto after = bad.read(2000ms);  // then the server closes
    ASSERT_FALSE(after);
    EXPECT_NE(after.error().code, client::ClientErrorCode::kTimeout);
  };
  auto bytes = [](std::string s) {
    std::vector<std::byte> b(s.size());
    std::memcpy(b.data(), s.data(), s.size());
    return b;
  };
  expect_error_then_close(bytes(std::string("GET / HTTP/1.1\r\n\r\n")), "", false);                 // not our framing
  expect_error_then_close(bytes(std::string("\xff\xff\xff\x7f\x03\x00\x00\x00", 8)), "too_large", true);  // 2 GB body
  expect_error_then_close(bytes(std::string("\x04\x00\x00\x00\x05\x00\x00\x00" "abcd", 12)), "unexpected message type", true);
  {  // Well-framed but wrong JSON: an error reply, the connection stays.
    auto c = connect(s.port);
    std::vector<std::byte> buf(64);
    buf.resize(*proto::encode_control("{\"type\":\"dance\"}", buf));
    ASSERT_TRUE(c->send_raw(buf));
    auto r = c->await_reply("never", 2000ms, [](const client::Message&) {});
    ASSERT_FALSE(r);
    EXPECT_EQ(r.error().server_code, "bad_field");
    proto::ControlRequest list;
    list.type = proto::RequestType::kList;
    ASSERT_TRUE(c->send_request(list));
    EXPECT_TRUE(c->await_reply("avatars", 2000ms, [](const client::Message&) {}));
  }
  StreamDecoder dec;
  const Received r = collect(*good, dec, 1, 30, 3000ms);
  EXPECT_GE(r.frames.at(0).size(), 30u);
}

TEST(Server, GracefulShutdownWithinASecond) {
  TestServer s(4, 60);
  auto a = connect(s.port);
  ASSERT_TRUE(a->send_request(subscribe(proto::Encoding::kMat43F32, proto::Space::kPalette)));
  Connection stalled;  // a peer that never drains must not hold the stop up
  stalled.set_receive_buffer(4096);
  ASSERT_TRUE(stalled.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(stalled.handshake("stalled", 2000ms));
  ASSERT_TRUE(stalled.send_request(subscribe(proto::Encoding::kMat43F32, proto::Space::kModel)));
  std::this_thread::sleep_for(500ms);
  EXPECT_LT(s.stop().count(), 1000);
  // The reading client sees the stream end cleanly (EOF after what was queued).
  bool eof = false;
  for (int i = 0; i < 200 && !eof; ++i) {
    auto m = a->read(1000ms);
    if (!m) eof = m.error().code == client::ClientErrorCode::kClosed;
  }
  EXPECT_TRUE(eof);
}

TEST(Server, HandshakeTimeoutAndMaxClients) {
  server::SessionConfig cfg;
  cfg.handshake_timeout = 300ms;
  TestServer s(1, 60, cfg, 2);
  {  // Connected but silent: bad_hello after the timeout, then closed.
    Connection silent;
    ASSERT_TRUE(silent.connect("127.0.0.1", s.port, 2000ms));
    auto r = silent.await_reply("never", 3000ms, [](const client::Message&) {});
    ASSERT_FALSE(r);
    EXPECT_EQ(r.error().server_code, "bad_hello") << r.error();
  }
  std::this_thread::sleep_for(100ms);  // let the server drop the silent session
  auto a = connect(s.port), b = connect(s.port);
  Connection third;
  ASSERT_TRUE(third.connect("127.0.0.1", s.port, 2000ms));
  auto w = third.handshake("third", 2000ms);
  ASSERT_FALSE(w);
  EXPECT_EQ(w.error().server_code, "server_full") << w.error();
}

TEST(Server, OverrunsSkipTicksInsteadOfBursting) {
  // 6,000 random 128-joint rigs at 240 Hz: each tick's work (advance and
  // sample, nothing subscribed, one tick thread: ~12 ms here, a third of the
  // deadlines run) exceeds the 4.2 ms period about three times. 24,000 demo
  // avatars no longer did once sampling got faster (97 % of the deadlines
  // ran), and took more memory.
  TestServer s(6000, 240, [](server::ServerOptions&) {}, [](std::vector<server::AvatarSpec>& specs) {
    for (server::AvatarSpec& spec : specs) {
      spec.file = "builtin:random";
      spec.joints = 128;
    }
  });
  auto c = connect(s.port);
  std::this_thread::sleep_for(1500ms);
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(c->send_request(stats));
  auto st = c->await_reply("stats", 5000ms, [](const client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  const double ran = (*st)["ticks"].get<double>(), skipped = (*st)["skipped_ticks"].get<double>();
  const double uptime = (*st)["uptime_s"].get<double>(), last_end = (*st)["last_tick_end_s"].get<double>();
  EXPECT_GT((*st)["late_ticks"].get<uint64_t>(), 0u);
  EXPECT_GT(skipped, 0);
  EXPECT_LT(ran, uptime * 240 * 0.9);  // it did not try to run every deadline (no burst)
  // Every deadline was either run or counted as skipped: tick numbers keep wall time. When the
  // last tick ended, the deadlines then passed were all accounted for (the next one is the one
  // after); a tick still running accounts for its own when it ends, so the reference is when the
  // last one ended, never now. The counts may be a tick newer than `last_end`.
  ASSERT_LE(last_end, uptime);
  EXPECT_GE(ran + skipped, std::floor(last_end * 240));
  EXPECT_LE(ran + skipped, std::floor(uptime * 240) + 2);
}

namespace {

// A server with one 1,000-joint avatar (48 KB MAT43 frames) beside the demo ones.
std::vector<server::LoadedAvatar> big_and_demo_scene() {
  std::vector<server::AvatarSpec> specs = server::demo_scene(2);
  server::AvatarSpec big;
  big.name = "big";
  big.file = server::kBuiltinRandom;
  big.joints = 1000;
  specs.push_back(big);
  return *server::load_scene(specs);
}

}  // namespace

// Defect: pipelined subscribes from a client that never reads made the server
// queue a SKELETON and new frame slots per request, 28 MB -> 3 GB and
// bad_alloc with six such clients. Every byte is now charged to the client.
TEST(Server, PipelinedSubscribeAttackStaysWithinTheMemoryBudget) {
  server::ServerOptions opt;
  opt.port = 0;
  opt.hz = 30;
  opt.handle_signals = false;
  opt.log_connections = false;
  opt.memory_budget_bytes = std::size_t(32) << 20;
  opt.session.limits.client_budget_bytes = std::size_t(4) << 20;
  server::ServerApp app(big_and_demo_scene(), opt);
  const uint16_t port = *app.listen();
  std::thread io([&] { app.run(); });
  const uint64_t rss_before = server::resident_bytes();

  // Eight attackers: every kind of the big avatar in turn, 4,000 requests each, never reading.
  const char* kinds[] = {R"("encoding":"MAT43_F32","space":"model")", R"("encoding":"MAT43_F32","space":"local")",
                         R"("encoding":"TRS_F32")", R"("encoding":"MAT43_F32")", R"("encoding":"TRS_Q")"};
  std::vector<std::byte> burst;
  for (int i = 0; i < 4000; ++i) {
    const std::string text = std::string(R"({"type":"subscribe","avatars":["big","big"],)") + kinds[i % 5] + "}";
    std::vector<std::byte> m(proto::kHeaderBytes + text.size());
    ASSERT_TRUE(proto::encode_control(text, m));
    burst.insert(burst.end(), m.begin(), m.end());
  }
  std::vector<std::unique_ptr<Connection>> attackers;
  std::vector<std::thread> senders;
  for (int i = 0; i < 8; ++i) {
    attackers.push_back(std::make_unique<Connection>());
    attackers.back()->set_receive_buffer(4096);
    ASSERT_TRUE(attackers.back()->connect("127.0.0.1", port, 2000ms));
    ASSERT_TRUE(attackers.back()->handshake("attacker", 2000ms));
  }
  for (auto& a : attackers) senders.emplace_back([&, c = a.get()] { (void)c->send_raw(burst); });

  auto good = connect(port);
  ASSERT_TRUE(good->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal, {"demo-0"})));
  StreamDecoder dec;
  uint64_t rss_max = 0;
  const Received r = collect(*good, dec, 1, 90, 6000ms, [&](const client::DecodedFrame&) {
    rss_max = std::max(rss_max, server::resident_bytes());
  });
  for (auto& t : senders) t.join();
  ASSERT_GE(r.frames.at(0).size(), 90u) << "the server stayed alive and kept streaming";
  // Under the sanitizers the allocators keep freed memory and the I/O thread
  // runs several times slower: only the budget accounting is judged there.
#if !defined(__SANITIZE_ADDRESS__) && !defined(__SANITIZE_THREAD__)
  for (std::size_t i = 1; i < r.frames.at(0).size(); ++i)
    EXPECT_EQ(r.frames.at(0)[i].sequence, r.frames.at(0)[i - 1].sequence + 1) << "frame " << i;
  EXPECT_LT(rss_max, rss_before + opt.memory_budget_bytes + (20u << 20))
      << "RSS " << rss_max / 1e6 << " MB, before " << rss_before / 1e6 << " MB";
#endif
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(good->send_request(stats));
  auto st = good->await_reply("stats", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(st);
  EXPECT_LE((*st)["client_bytes"].get<uint64_t>(), opt.memory_budget_bytes);
  std::fprintf(stderr, "RSS before %.1f MB, max %.1f MB\n", rss_before / 1e6, rss_max / 1e6);
  attackers.clear();
  app.request_stop();
  io.join();
}

// Defect: clients that sent HELLO and then nothing held --max-clients slots forever.
TEST(Server, IdleClientsAreClosedAndConnectionsPerAddressAreCapped) {
  server::SessionConfig cfg;
  cfg.idle_timeout = 400ms;
  server::ServerOptions opt;
  opt.port = 0;
  opt.hz = 60;
  opt.handle_signals = false;
  opt.log_connections = false;
  opt.session = cfg;
  opt.max_per_address = 3;
  auto loaded = server::load_scene(server::demo_scene(1));
  server::ServerApp app(*loaded, opt);
  const uint16_t port = *app.listen();
  std::thread io([&] { app.run(); });
  {
    auto idle = connect(port);
    auto subscribed = connect(port);
    ASSERT_TRUE(subscribed->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
    auto third = connect(port);
    Connection fourth;  // over the per-address cap
    ASSERT_TRUE(fourth.connect("127.0.0.1", port, 2000ms));
    auto w = fourth.handshake("fourth", 2000ms);
    ASSERT_FALSE(w);
    EXPECT_EQ(w.error().server_code, "address_limit") << w.error();
    const auto t0 = std::chrono::steady_clock::now();
    auto r = idle->await_reply("never", 3000ms, [](const client::Message&) {});
    ASSERT_FALSE(r);
    EXPECT_EQ(r.error().server_code, "idle") << r.error();
    EXPECT_LT(std::chrono::steady_clock::now() - t0, 1500ms);
    // The subscribed client is kept although it sends nothing.
    StreamDecoder dec;
    const Received frames = collect(*subscribed, dec, 1, 60, 3000ms);
    EXPECT_GE(frames.frames.at(0).size(), 60u);
  }
  app.request_stop();
  io.join();
}

// Defect: `set` kept any finite seek as the clock's time; at 1e300 adding a
// tick's dt changed nothing and the avatar froze for every client.
TEST(Server, AFarSeekIsReducedAndTheAvatarKeepsMoving) {
  TestServer s(1, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal, {"demo-0"})));
  StreamDecoder dec;
  for (double seek : {1e300, -1e12, 1e12 + 0.25}) {
    proto::ControlRequest set;
    set.type = proto::RequestType::kSet;
    set.avatar = "demo-0";
    set.seek = seek;
    ASSERT_TRUE(c->send_request(set));
    ASSERT_TRUE(c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); }));
    const Received r = collect(*c, dec, 1, 20, 2000ms);
    ASSERT_GE(r.frames.at(0).size(), 20u);
    // 1 s walk at 60 Hz: each frame a sixtieth further per tick (mod 1), from
    // the fifth on (after the command). Time follows the tick number, so a
    // tick skipped under load moves the clip on by its sixtieth too.
    for (std::size_t i = 5; i < r.frames.at(0).size(); ++i) {
      const proto::PoseHeader &f0 = r.frames.at(0)[i - 1], &f1 = r.frames.at(0)[i];
      EXPECT_GE(f1.sample_time, 0.0f);
      EXPECT_LT(f1.sample_time, 1.0f);
      const float expected = std::fmod(float(f1.tick - f0.tick) / 60, 1.0f);
      EXPECT_NEAR(std::fmod(f1.sample_time - f0.sample_time + 1.0f, 1.0f), expected, 1e-3f)
          << "seek " << seek << " frame " << i;
    }
  }
}

// Defect: with nothing left to send, a stop still waited for its 0.7 s hard
// deadline; it now ends as soon as the last client has closed.
TEST(Server, AStopEndsOnceTheLastClientHasClosed) {
  {
    TestServer idle(1, 60);
    EXPECT_LT(idle.stop().count(), 300);
  }
  TestServer s(1, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  StreamDecoder dec;
  ASSERT_GE(collect(*c, dec, 1, 10, 2000ms).frames.at(0).size(), 10u);
  EXPECT_LT(s.stop().count(), 300) << "a reading client flushes at once";
}

namespace {

proto::ControlRequest set_lod(const std::string& avatar, uint8_t lod) {
  proto::ControlRequest set;
  set.type = proto::RequestType::kSet;
  set.avatar = avatar;
  set.lod = lod;
  return set;
}

}  // namespace

// Fill across the threads (PROTOCOL.md §6 "Interpolated frames"): a fill
// subscription to an avatar at lod 4 gets a frame on every tick, three of
// four flagged interpolated with the sequence of the exact frame before them;
// a plain subscription on another connection gets only the exact ones.
TEST(Server, AFillSubscriptionGetsEveryTickAndAPlainOneOnlyTheExactFrames) {
  TestServer s(1, 60);
  auto filled = connect(s.port);
  auto plain = connect(s.port);
  proto::ControlRequest sub = subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal);
  ASSERT_TRUE(plain->send_request(sub));
  sub.fill = true;
  ASSERT_TRUE(filled->send_request(sub));
  StreamDecoder dec, plain_dec;
  ASSERT_TRUE(filled->send_request(set_lod("demo-0", 4)));
  auto ok = filled->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  const Received f = collect(*filled, dec, 1, 48, 5000ms);
  const Received p = collect(*plain, plain_dec, 1, 12, 5000ms);
  const auto& fill = f.frames.at(0);
  ASSERT_GE(fill.size(), 48u);
  std::size_t interpolated = 0;
  // The first frames may predate the command (the reply and frames race).
  for (std::size_t i = 9; i < fill.size(); ++i) {
    EXPECT_EQ(proto::pose_lod_rate(fill[i].flags), 4u) << i;
    if (!fill[i].interpolated()) {
      EXPECT_EQ(fill[i].sequence, fill[i - 1].sequence + 1) << i;
      continue;
    }
    ++interpolated;
    EXPECT_EQ(fill[i].sequence, fill[i - 1].sequence) << i;
    // One tick on, unless the loaded machine made the server skip one.
    EXPECT_GE(fill[i].tick, fill[i - 1].tick + 1) << i;
  }
  EXPECT_GE(interpolated, (fill.size() - 9) * 3 / 4 - 3);
  for (const proto::PoseHeader& h : p.frames.at(0)) EXPECT_FALSE(h.interpolated());
}

// Level of detail (PROTOCOL.md §4, §6), the budget off: `set` lod 2 makes an
// avatar produce a frame every 2nd tick, on the ticks of its phase (id % 2),
// each sequence step 1 and flagged rate 2, sampled exactly at its
// sample_time; the other avatar stays at every tick; "auto" brings it back.
TEST(Server, AForcedLodTwoSendsEverySecondTickFlaggedAndExact) {
  TestServer s(2, 60);
  auto c = connect(s.port);
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  StreamDecoder dec;
  ASSERT_TRUE(c->send_request(set_lod("demo-1", 2)));
  auto ok = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  const anim::SkinAsset& skin = demo_asset().skins[0];
  anim::SkeletonPose ref(skin.skeleton);
  float worst_rot = 0;
  Received r = collect(*c, dec, 2, 40, 5000ms, [&](const client::DecodedFrame& f) {
    anim::update_pose(skin.skeleton, skin.clips[f.header.clip], f.header.sample_time, ref);
    for (std::size_t i = 0; i < ref.locals.size(); ++i)
      worst_rot = std::max(worst_rot, anim::angle_between(f.avatar->locals[i].rotation, ref.locals[i].rotation));
  });
  ASSERT_EQ(r.frames.size(), 2u);
  // The first frames may predate the command (the reply and frames race).
  const auto& slow = r.frames[1];
  ASSERT_GE(slow.size(), 40u);
  std::size_t two_steps = 0;
  for (std::size_t i = 6; i < slow.size(); ++i) {
    EXPECT_EQ(proto::pose_lod_rate(slow[i].flags), 2u) << i;
    EXPECT_EQ(slow[i].sequence, slow[i - 1].sequence + 1) << i;  // no frame lost: one per update
    const uint64_t step = slow[i].tick - slow[i - 1].tick;
    EXPECT_GE(step, 2u) << i;  // never two updates in a row at rate 2
    // On its phase; a tick the server skipped (a busy machine) may delay one update.
    if (step == 2) {
      ++two_steps;
      EXPECT_EQ(slow[i].tick % 2, 1u) << i;
    }
  }
  EXPECT_GE(two_steps, slow.size() - 6 - 4);
  for (std::size_t i = 1; i < r.frames[0].size(); ++i) EXPECT_EQ(proto::pose_lod_rate(r.frames[0][i].flags), 1u);
  // A frame at rate 2 is the clip at its sample time, as at rate 1 (TRS_Q's bound).
  EXPECT_LE(worst_rot * 180 / anim::kPi, 0.009f);
  // Its clock keeps wall time: 2 ticks of playback per frame.
  const double played = double(slow.back().sample_time) - double(slow[6].sample_time);
  const double expected = double(slow.back().tick - slow[6].tick) / 60.0;
  const double off = played - expected;
  EXPECT_NEAR(off - std::round(off), 0.0, 1e-3);  // the walk loops every second

  const nlohmann::json list = request_reply(*c, dec, proto::RequestType::kList, "avatars");
  EXPECT_EQ(list["avatars"][0]["lod"], "auto");
  EXPECT_EQ(list["avatars"][0]["update_rate"], 1);
  EXPECT_EQ(list["avatars"][1]["lod"], 2);
  EXPECT_EQ(list["avatars"][1]["update_rate"], 2);
  std::this_thread::sleep_for(200ms);  // the counts are published every 8 ticks
  const nlohmann::json stats = request_reply(*c, dec, proto::RequestType::kStats, "stats");
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["1"], 1);
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["2"], 1);
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["4"], 0);
  EXPECT_EQ(stats["lod"]["tick_budget_us"], 0.0);  // off in this server

  ASSERT_TRUE(c->send_request(set_lod("demo-1", proto::kLodAuto)));
  ok = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  r = collect(*c, dec, 2, 20, 3000ms);
  const auto& back = r.frames[1];
  ASSERT_GE(back.size(), 20u);
  for (std::size_t i = 6; i < back.size(); ++i) EXPECT_EQ(proto::pose_lod_rate(back[i].flags), 1u) << i;

  proto::ControlRequest bad = set_lod("demo-0", 3);
  ASSERT_TRUE(c->send_request(bad));
  auto err = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_FALSE(err);
  EXPECT_EQ(err.error().server_code, "bad_field");
}

// The budget at work without depending on the machine's speed: a budget of
// 10^-6 % of the period (0.17 ns) is passed by any tick that does work, so
// every auto avatar ends at rate 4, on its phase (id % 4); an avatar fixed
// at lod 1 stays at every tick; stats counts them.
TEST(Server, OverTheBudgetAutoAvatarsDropToRateFourAndFixedOnesStay) {
  TestServer s(4, 60, [](server::ServerOptions& opt) { opt.tick_budget_percent = 1e-6; });
  auto c = connect(s.port);
  StreamDecoder dec;
  ASSERT_TRUE(c->send_request(set_lod("demo-3", 1)));
  auto ok = c->await_reply("ok", 2000ms, [&](const client::Message& m) { (void)dec.handle(m); });
  ASSERT_TRUE(ok) << ok.error();
  ASSERT_TRUE(c->send_request(subscribe(proto::Encoding::kTrsQ, proto::Space::kLocal)));
  // Three decisions (8 ticks apart) take an avatar 1 -> 2 -> 4; wait for
  // frames at rate 4 from each auto avatar, then for a run of them.
  Received r = collect(*c, dec, 4, 40, 8000ms);
  ASSERT_EQ(r.frames.size(), 4u);
  for (uint32_t id = 0; id < 3; ++id) {
    const auto& f = r.frames[id];
    std::size_t first4 = 0;
    while (first4 < f.size() && proto::pose_lod_rate(f[first4].flags) != 4) ++first4;
    ASSERT_LT(first4 + 10, f.size()) << "avatar " << id << " never ran at rate 4";
    for (std::size_t i = first4 + 2; i < f.size(); ++i) {
      EXPECT_EQ(proto::pose_lod_rate(f[i].flags), 4u) << id << " " << i;  // no recovery: the cost never falls below
      EXPECT_EQ(f[i].sequence, f[i - 1].sequence + 1);
      // Due on the first tick after the last update that is on its phase
      // (id % 4): 4 ticks on from an update on its phase. An update on a
      // later tick (the server skipped the due one on a busy machine) is off
      // its phase, and the next is due on the first phase tick after it, 1 to
      // 4 ticks on (AvatarSim::schedule_next_update).
      const uint64_t due = f[i - 1].tick + 1 + (id + 4 - (f[i - 1].tick + 1) % 4) % 4;
      EXPECT_GE(f[i].tick, due) << id << " " << i;
    }
  }
  for (const auto& h : r.frames[3]) EXPECT_EQ(proto::pose_lod_rate(h.flags), 1u);
  const nlohmann::json stats = request_reply(*c, dec, proto::RequestType::kStats, "stats");
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["1"], 1);
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["2"], 0);
  EXPECT_EQ(stats["lod"]["avatars_by_rate"]["4"], 3);
  EXPECT_GT(stats["lod"]["smoothed_tick_us"].get<double>(), stats["lod"]["tick_budget_us"].get<double>());
  const nlohmann::json list = request_reply(*c, dec, proto::RequestType::kList, "avatars");
  EXPECT_EQ(list["avatars"][0]["update_rate"], 4);
  EXPECT_EQ(list["avatars"][3]["update_rate"], 1);
}
