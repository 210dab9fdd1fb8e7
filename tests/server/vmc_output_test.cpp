// VMC output on loopback: an in-process server sends one demo avatar to a
// UDP socket this test bound on 127.0.0.1 port 0. Every datagram is parsed
// here (OSC 1.0 bundle framing, then liblo's message parser) and checked
// against the VMC spec (addresses, type tags, <= 1,200 bytes, the bone set)
// and against sampling the same avatar with anim/, converted to Unity
// coordinates by the closed form (-x, y, z) / (x, -y, -z, w).
#include <chrono>
#include <cmath>
#include <cstring>
#include <map>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <gtest/gtest.h>
#include <lo/lo_lowlevel.h>

#include "anim/gltf_import.h"
#include "anim/pose.h"
#include "anim/rig_document.h"
#include "client/connection.h"
#include "server/server_app.h"
#include "tests/support/scene_assets.h"
#include "tests/support/test_server.h"
#include "vmc/lo_args.h"

namespace {

namespace asio = boost::asio;
using asio::ip::udp;
using namespace posecast;

// The demo avatar's joints and the HumanBodyBones names VMC receivers expect for them.
const std::map<std::string, std::string> kDemoBones = {
    {"hips", "Hips"}, {"spine", "Spine"}, {"chest", "Chest"}, {"chest_upper", "UpperChest"}, {"neck", "Neck"},
    {"head", "Head"}, {"shoulder.L", "LeftShoulder"}, {"upper_arm.L", "LeftUpperArm"}, {"forearm.L", "LeftLowerArm"},
    {"hand.L", "LeftHand"}, {"shoulder.R", "RightShoulder"}, {"upper_arm.R", "RightUpperArm"},
    {"forearm.R", "RightLowerArm"}, {"hand.R", "RightHand"}, {"thigh.L", "LeftUpperLeg"}, {"shin.L", "LeftLowerLeg"},
    {"foot.L", "LeftFoot"}, {"toe.L", "LeftToes"}, {"thigh.R", "RightUpperLeg"}, {"shin.R", "RightLowerLeg"},
    {"foot.R", "RightFoot"}, {"toe.R", "RightToes"}};

struct BoneValues {
  float v[7];  // position xyz, rotation xyzw
};
struct VmcFrame {
  float time = 0;
  BoneValues root{};
  std::map<std::string, BoneValues> bones;
  int ok = 0;
};

struct Receiver {
  asio::io_context io;
  udp::socket socket{io, udp::endpoint(asio::ip::make_address("127.0.0.1"), 0)};
  std::vector<std::size_t> datagram_sizes;
  std::vector<std::string> errors;
  std::vector<VmcFrame> frames;
  VmcFrame current;
  bool in_frame = false;

  uint16_t port() const { return socket.local_endpoint().port(); }

  void parse_message(const std::byte* data, std::size_t size) {
    int result = 0;
    lo_message m = lo_message_deserialise(const_cast<std::byte*>(data), size, &result);
    if (m == nullptr) return errors.push_back("liblo refused a message: " + std::to_string(result));
    const std::string address(reinterpret_cast<const char*>(data));
    const std::string types = lo_message_get_types(m);
    lo_arg** argv = lo_message_get_argv(m);
    auto values = [&] {
      BoneValues b{};
      for (int i = 0; i < 7; ++i) b.v[i] = vmc::arg_f(argv[1 + i]);
      return b;
    };
    if (address == "/VMC/Ext/Root/Pos") {
      if (types != "sfffffff" || std::strcmp(vmc::arg_s(argv[0]), "root") != 0) errors.push_back("root: " + types);
      else current = VmcFrame{}, current.root = values(), in_frame = true;
    } else if (address == "/VMC/Ext/Bone/Pos") {
      if (types != "sfffffff") errors.push_back("bone: " + types);
      else if (in_frame && !current.bones.emplace(vmc::arg_s(argv[0]), values()).second) errors.push_back(std::string("bone twice: ") + vmc::arg_s(argv[0]));
    } else if (address == "/VMC/Ext/OK") {
      if (types != "i") errors.push_back("OK: " + types);
      else current.ok = vmc::arg_i(argv[0]);
    } else if (address == "/VMC/Ext/T") {
      if (types != "f") errors.push_back("T: " + types);
      else if (in_frame) current.time = vmc::arg_f(argv[0]), frames.push_back(current), in_frame = false;
    } else {
      errors.push_back("unexpected address " + address);
    }
    lo_message_free(m);
  }

  void parse_datagram(const std::byte* d, std::size_t n) {
    datagram_sizes.push_back(n);
    if (n < 16 || std::memcmp(d, "#bundle\0", 8) != 0) return errors.push_back("not a bundle");
    std::size_t at = 16;
    while (at + 4 <= n) {
      const auto* p = reinterpret_cast<const unsigned char*>(d + at);
      const std::size_t size = (std::size_t(p[0]) << 24) | (std::size_t(p[1]) << 16) | (std::size_t(p[2]) << 8) | p[3];
      if (size % 4 != 0 || at + 4 + size > n) return errors.push_back("bad element size");
      parse_message(d + at + 4, size);
      at += 4 + size;
    }
    if (at != n) errors.push_back("trailing bytes");
  }

  // Until `want` whole frames arrived or the deadline passed.
  void receive(std::size_t want, std::chrono::seconds limit) {
    socket.non_blocking(true);
    std::byte buffer[65536];
    const auto deadline = std::chrono::steady_clock::now() + limit;
    while (frames.size() < want && std::chrono::steady_clock::now() < deadline) {
      udp::endpoint from;
      boost::system::error_code ec;
      const std::size_t n = socket.receive_from(asio::buffer(buffer), from, 0, ec);
      if (ec == asio::error::would_block) {
        std::this_thread::sleep_for(std::chrono::milliseconds(1));
        continue;
      }
      ASSERT_FALSE(ec) << ec.message();
      parse_datagram(buffer, n);
    }
  }
};

// The server with VMC outputs to `targets`.
std::unique_ptr<test::TestServer> vmc_server(int avatars, int hz, std::vector<server::VmcTarget> targets, uint32_t divisor) {
  return std::make_unique<test::TestServer>(avatars, hz, [&](server::ServerOptions& opt) {
    opt.vmc_out = std::move(targets);
    opt.vmc_rate_divisor = divisor;
  });
}

// One demo avatar walking (walk_forward, root motion "apply") at update
// policy `lod`, sent to a VMC receiver on `port`.
std::unique_ptr<test::TestServer> walking_vmc_server(int hz, uint16_t port, uint8_t lod) {
  return std::make_unique<test::TestServer>(
      1, hz, [&](server::ServerOptions& opt) { opt.vmc_out = {{"127.0.0.1", port, "demo-0"}}; },
      [&](std::vector<server::AvatarSpec>& specs) {
        specs[0].clip = "walk_forward";
        specs[0].root_motion = anim::RootMotionMode::kApply;
        specs[0].lod = lod;
      });
}

float wrap01(double t) { return float(t - std::floor(t)); }

TEST(VmcOutput, DemoAvatarAgreesWithSampling) {
  constexpr int kHz = 60;
  Receiver rx;
  // demo-1 of 2 starts half a walk cycle in (server::demo_scene's phases).
  const auto server = vmc_server(2, kHz, {{"127.0.0.1", rx.port(), "demo-1"}}, 1);
  rx.receive(30, std::chrono::seconds(10));
  ASSERT_GE(rx.frames.size(), 30u);
  EXPECT_TRUE(rx.errors.empty()) << rx.errors.front();
  for (std::size_t n : rx.datagram_sizes) EXPECT_LE(n, 1200u);
  // 22 bones of about 80 bytes: more than one datagram per frame.
  EXPECT_GT(rx.datagram_sizes.size(), rx.frames.size());

  auto asset = anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  ASSERT_TRUE(asset);
  const anim::Skeleton& sk = asset->skins[0].skeleton;
  anim::SkeletonPose pose(sk);
  // TRS_F32 carries f32 exactly; what remains is the double clock rounded to a f32 sample time.
  constexpr float kTolerance = 1e-4f;
  for (const VmcFrame& f : rx.frames) {
    EXPECT_EQ(f.ok, 1);
    std::set<std::string> names;
    for (const auto& [name, v] : f.bones) names.insert(name);
    std::set<std::string> expected;
    for (const auto& [joint, bone] : kDemoBones) expected.insert(bone);
    ASSERT_EQ(names, expected);
    // /VMC/Ext/T is the server tick in seconds; tick k samples at phase + k / hz.
    const double tick = std::round(double(f.time) * kHz);
    ASSERT_TRUE(anim::update_pose(sk, asset->skins[0].clips[0], wrap01(0.5 + tick / kHz), pose));
    // The Avatar helper above the hips is the root: identity in the demo.
    for (int i = 0; i < 6; ++i) EXPECT_NEAR(f.root.v[i], 0, kTolerance);
    EXPECT_NEAR(std::fabs(f.root.v[6]), 1, kTolerance);
    for (std::size_t node = 0; node < sk.node_count(); ++node) {
      const auto it = kDemoBones.find(sk.node_names[node]);
      if (it == kDemoBones.end()) continue;
      const BoneValues& got = f.bones.at(it->second);
      const anim::Transform& l = pose.locals[node];
      const float want[7] = {-l.translation.x, l.translation.y, l.translation.z,
                             l.rotation.x, -l.rotation.y, -l.rotation.z, l.rotation.w};
      // q and -q are the same rotation.
      const float sign = (got.v[3] * want[3] + got.v[4] * want[4] + got.v[5] * want[5] + got.v[6] * want[6]) < 0 ? -1.f : 1.f;
      for (int i = 0; i < 7; ++i)
        EXPECT_NEAR(got.v[i], (i >= 3 ? sign : 1.f) * want[i], kTolerance)
            << it->second << " component " << i << " at tick " << tick;
    }
  }
}

// Root motion (PROTOCOL.md §6) over VMC: demo-0 plays walk_forward with
// root_motion apply from the start, so at tick k (clip time k / hz, phase 0)
// the world transform is the clip's hips frame unrolled: z = 1.2 k / hz, the
// sway x = 0.02 sin(2 pi t), yaw 5 sin(2 pi t) degrees (anim/demo_avatar.cpp).
// /VMC/Ext/Root/Pos carries it (in Unity space: x mirrored, quaternion
// (x, -y, -z, w)); the Hips bone is in place (no horizontal translation).
TEST(VmcOutput, RootMotionRidesInRootPos) {
  constexpr int kHz = 60;
  Receiver rx;
  const auto server = walking_vmc_server(kHz, rx.port(), proto::kLodAuto);
  rx.receive(80, std::chrono::seconds(10));
  ASSERT_GE(rx.frames.size(), 80u);
  EXPECT_TRUE(rx.errors.empty()) << rx.errors.front();
  double prev_z = -1;
  for (const VmcFrame& f : rx.frames) {
    const double t = std::round(double(f.time) * kHz) / kHz, p = 2 * 3.14159265358979 * t;
    const double yaw = 5 * 3.14159265358979 / 180 * std::sin(p);
    EXPECT_NEAR(f.root.v[2], anim::kDemoStrideSpeed * t, 1e-3) << "t " << t;
    EXPECT_NEAR(f.root.v[0], -0.02 * std::sin(p), 2e-4) << "t " << t;  // 30 keys of a sine: chord error 1.1e-4
    EXPECT_NEAR(f.root.v[1], 0, 1e-6);
    // The yaw's 30 keys of a 5-degree sine interpolate within 0.0873 (2 pi / 30)^2 / 8 = 4.8e-4 rad
    // of it (the chord error), half of that in sin(yaw / 2).
    EXPECT_NEAR(f.root.v[4], -std::sin(yaw / 2), 2.5e-4) << "t " << t;
    EXPECT_GT(f.root.v[2], prev_z);
    prev_z = f.root.v[2];
    const BoneValues& hips = f.bones.at("Hips");
    EXPECT_EQ(hips.v[0], 0.0f);
    EXPECT_EQ(hips.v[2], 0.0f);
  }
  EXPECT_GT(prev_z, anim::kDemoStrideSpeed);  // past one loop (1 s) without snapping back
}

// An avatar at every 4th tick (lod 4) still reaches a VMC receiver on every
// tick: the output takes fill frames (PROTOCOL.md §6), which interpolate the
// world transform too, so the walk's z (linear in time) stays on its line.
TEST(VmcOutput, ALodFourAvatarIsSentOnEveryTickInterpolated) {
  constexpr int kHz = 60;
  Receiver rx;
  const auto server = walking_vmc_server(kHz, rx.port(), 4);
  rx.receive(40, std::chrono::seconds(10));
  ASSERT_GE(rx.frames.size(), 40u);
  EXPECT_TRUE(rx.errors.empty()) << rx.errors.front();
  std::size_t one_tick_steps = 0;
  for (std::size_t i = 1; i < rx.frames.size(); ++i) {
    const double t = std::round(double(rx.frames[i].time) * kHz) / kHz;
    one_tick_steps += std::round(double(rx.frames[i].time - rx.frames[i - 1].time) * kHz) == 1;
    EXPECT_NEAR(rx.frames[i].root.v[2], anim::kDemoStrideSpeed * t, 1e-3) << "t " << t;
  }
  // Not every 4th: a loaded machine may skip a tick or the I/O thread pass one over.
  EXPECT_GE(one_tick_steps, (rx.frames.size() - 1) * 3 / 4);
}

TEST(VmcOutput, RateDivisorSendsEveryDthTick) {
  constexpr int kHz = 60;
  Receiver rx;
  const auto server = vmc_server(1, kHz, {{"127.0.0.1", rx.port(), ""}}, 3);
  rx.receive(10, std::chrono::seconds(10));
  ASSERT_GE(rx.frames.size(), 10u);
  EXPECT_TRUE(rx.errors.empty()) << rx.errors.front();
  // The divisor counts frames (sequence % 3), /VMC/Ext/T counts ticks: a
  // tick the server skipped under load, or a frame the I/O thread passed over
  // for a newer one, makes a step longer than 3 ticks. What the divisor
  // promises is that no step is shorter, and that an unloaded run is all 3s.
  std::size_t steps_of_three = 0;
  for (std::size_t i = 1; i < rx.frames.size(); ++i) {
    const double step = std::round(double(rx.frames[i].time - rx.frames[i - 1].time) * kHz);
    EXPECT_GE(step, 3) << "frame " << i;
    steps_of_three += step == 3;
  }
  EXPECT_GE(2 * steps_of_three, rx.frames.size() - 1);
}

// How many frames arrived per /VMC/Ext/T: one per avatar sent on that tick.
std::map<float, int> frames_per_tick(const std::vector<VmcFrame>& frames) {
  std::map<float, int> n;
  for (const VmcFrame& f : frames) ++n[f.time];
  return n;
}

// Reads what was sent before a change took effect, so what follows is after it.
void drain(Receiver& rx) {
  std::this_thread::sleep_for(std::chrono::milliseconds(150));
  rx.socket.non_blocking(true);
  std::byte buffer[65536];
  udp::endpoint from;
  boost::system::error_code ec;
  while (!ec) rx.socket.receive_from(asio::buffer(buffer), from, 0, ec);
  rx.frames.clear();
}

TEST(VmcOutput, FollowsAvatarsAddedAndRemovedAtRunTime) {
  // Its rig.glb has no humanoid bones: added, it plays for clients but has
  // no VMC bone map.
  const test::SceneAssets assets;
  Receiver rx;
  auto server = std::make_unique<test::TestServer>(1, 60, [&](server::ServerOptions& opt) {
    opt.vmc_out = {{"127.0.0.1", rx.port(), ""}};  // every avatar
    opt.assets = assets.dir;
  });
  client::Connection control;
  ASSERT_TRUE(control.connect("127.0.0.1", server->port, std::chrono::milliseconds(2000)));
  ASSERT_TRUE(control.handshake("vmc-scene-test", std::chrono::milliseconds(2000)));
  auto ask = [&](proto::RequestType type, const char* name, std::optional<std::string> file, std::string_view reply) {
    ASSERT_TRUE(control.send_request(test::scene_edit(type, name, std::move(file))));
    auto got = control.await_reply(reply, std::chrono::milliseconds(5000), [](const client::Message&) {});
    ASSERT_TRUE(got) << name << ": " << got.error();
  };
  auto ticks_with = [&](int avatars) {
    drain(rx);
    rx.receive(24, std::chrono::seconds(10));
    int n = 0;
    for (const auto& [t, count] : frames_per_tick(rx.frames)) {
      EXPECT_LE(count, avatars) << "tick " << t * 60;
      n += count == avatars;
    }
    return n;
  };

  EXPECT_GE(ticks_with(1), 20);
  ask(proto::RequestType::kAddAvatar, "late", std::nullopt, "added");  // the built-in humanoid
  EXPECT_GE(ticks_with(2), 10);  // both avatars on (nearly) every tick
  ask(proto::RequestType::kAddAvatar, "rig", "rig.glb", "added");
  EXPECT_GE(ticks_with(2), 10);  // the rig is not sent
  ask(proto::RequestType::kReload, "late", std::nullopt, "reloaded");
  EXPECT_GE(ticks_with(2), 10);  // the reloaded humanoid is sent on
  ask(proto::RequestType::kRemoveAvatar, "late", std::nullopt, "removed");
  EXPECT_GE(ticks_with(1), 20);
  // A start-up avatar a VMC output sends can be removed too; then nothing is sent.
  ask(proto::RequestType::kRemoveAvatar, "demo-0", std::nullopt, "removed");
  drain(rx);
  rx.receive(1, std::chrono::seconds(1));
  EXPECT_TRUE(rx.frames.empty());
  EXPECT_TRUE(rx.errors.empty()) << rx.errors.front();
  server->stop();
  EXPECT_EQ(server->app->vmc_stats().unmapped_avatars, 1u);  // the rig, logged as vmc_out_skipped
}

TEST(VmcOutput, TargetsParseAndOpenErrorsAreNamed) {
  auto t = server::parse_vmc_target("127.0.0.1:39540@walker");
  ASSERT_TRUE(t);
  EXPECT_EQ(t->host, "127.0.0.1");
  EXPECT_EQ(t->port, 39540);
  EXPECT_EQ(t->avatar, "walker");
  t = server::parse_vmc_target("localhost");
  ASSERT_TRUE(t);
  EXPECT_EQ(t->port, 39539);  // VMC's default receiver port
  EXPECT_TRUE(t->avatar.empty());
  t = server::parse_vmc_target("[::1]:4000");
  ASSERT_TRUE(t);
  EXPECT_EQ(t->host, "::1");
  EXPECT_EQ(t->port, 4000);
  for (const char* bad : {"", ":39539", "host:", "host:0", "host:70000", "host:12ab", "host@", "[::1", "[::1]x"})
    EXPECT_FALSE(server::parse_vmc_target(bad)) << bad;

  auto loaded = server::load_scene(server::demo_scene(1));
  ASSERT_TRUE(loaded);
  server::ServerOptions opt;
  opt.port = 0;
  opt.handle_signals = false;
  opt.vmc_out = {{"127.0.0.1", 39539, "nobody"}};
  server::ServerApp app(*loaded, opt);
  auto r = app.open_vmc();
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().find("nobody"), std::string::npos) << r.error();
}

}  // namespace
