// The server's UDP channel (PROTOCOL.md §12) on 127.0.0.1, in-process: a
// subscribe with "udp": true gets a token and the port; nothing is sent
// before an ack datagram with that token arrives; then keyframes and deltas
// that decode (UdpReceiver) to poses within TRS_Q's bounds of sampling the
// same clip here; garbage, wrong tokens and replayed acks are dropped and
// counted in `stats`. Every wait is bounded.
#include <chrono>
#include <cmath>
#include <set>
#include <thread>

#include <boost/asio/ip/udp.hpp>
#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/pose.h"
#include "anim/rig_document.h"
#include "anim/root_motion.h"
#include "client/connection.h"
#include "netsim/impairment.h"
#include "proto/skeleton_message.h"
#include "proto/udp_receiver.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace std::chrono_literals;
namespace asio = boost::asio;
using asio::ip::udp;

namespace {

struct UdpClient {
  asio::io_context io;
  udp::socket socket{io};
  udp::endpoint server;
  UdpClient(uint16_t port) : server(asio::ip::make_address("127.0.0.1"), port) {
    socket.open(udp::v4());
    socket.bind(udp::endpoint(asio::ip::make_address("127.0.0.1"), 0));
    socket.non_blocking(true);  // receive() polls until its deadline (asio would wait through SO_RCVTIMEO)
  }
  void send(std::span<const std::byte> d) { socket.send_to(asio::buffer(d.data(), d.size()), server); }
  void send(const proto::AckDatagram& a) {
    std::byte buf[proto::kMaxDatagramBytes];
    send(std::span(buf, *proto::encode(a, buf)));
  }
  // One datagram, or 0 bytes after 100 ms.
  std::size_t receive(std::span<std::byte> out) {
    const auto deadline = std::chrono::steady_clock::now() + 100ms;
    do {
      boost::system::error_code ec;
      udp::endpoint from;
      const std::size_t n = socket.receive_from(asio::buffer(out.data(), out.size()), from, 0, ec);
      if (!ec) return n;
      std::this_thread::sleep_for(1ms);
    } while (std::chrono::steady_clock::now() < deadline);
    return 0;
  }
};

proto::ControlRequest udp_subscribe(proto::Encoding e = proto::Encoding::kTrsQ) {
  proto::ControlRequest r;
  r.type = proto::RequestType::kSubscribe;
  r.encoding = e;
  r.udp = true;
  return r;
}

// Connects `c` to the server on `port` and asks for a UDP subscription: the reply.
client::ClientResult<nlohmann::json> subscribe_over_udp(client::Connection& c, uint16_t port) {
  if (auto r = c.connect("127.0.0.1", port, 2000ms); !r) return tl::unexpected(r.error());
  if (auto r = c.handshake("udp-test", 2000ms); !r) return tl::unexpected(r.error());
  if (auto r = c.send_request(udp_subscribe()); !r) return tl::unexpected(r.error());
  return c.await_reply("subscribed", 2000ms, [](const client::Message&) {});
}

}  // namespace

TEST(ServerUdp, DeltasToTheTokensEndpointOnlyAndHostileDatagramsCounted) {
  test::TestServer s(2, 60, {}, 1024, false, true);
  ASSERT_NE(s.udp_port, 0);
  client::Connection c;
  auto reply = subscribe_over_udp(c, s.port);
  ASSERT_TRUE(reply) << reply.error().message;
  ASSERT_TRUE(reply->contains("udp"));
  EXPECT_EQ((*reply)["udp"]["port"], s.udp_port);
  const uint64_t token = std::stoull((*reply)["udp"]["token"].get<std::string>(), nullptr, 16);
  ASSERT_NE(token, 0u);
  proto::UdpReceiver receiver(token);
  for (int got = 0; got < 2;) {  // the two SKELETONs follow the reply
    auto m = c.read(2000ms);
    ASSERT_TRUE(m);
    if (m->type != proto::MessageType::kSkeleton) continue;
    proto::SkeletonMessage sk;
    ASSERT_TRUE(proto::decode(m->body, sk));
    receiver.add_avatar(sk.avatar_id, proto::PoseLayout::from(sk));
    ++got;
  }

  UdpClient u(s.udp_port), stranger(s.udp_port);
  std::byte buf[proto::kMaxDatagramBytes + 1];
  // Garbage, and an ack with a wrong token: dropped, and nothing comes back.
  const std::byte garbage[5] = {std::byte{0x50}, std::byte{0x43}, std::byte{0x53}, std::byte{0x55}, std::byte{2}};
  stranger.send(garbage);
  stranger.send(proto::AckDatagram{.token = token + 1, .packet_sequence = 0});
  // Before any valid datagram the server knows no endpoint: nothing arrives.
  EXPECT_EQ(u.receive(buf), 0u);
  EXPECT_EQ(stranger.receive(buf), 0u);

  // The "here I am" ack binds this socket's endpoint; frames follow.
  const proto::AckDatagram hello = receiver.make_ack();  // packet 0, no entries yet
  ASSERT_EQ(hello.count, 0);
  u.send(hello);
  static const anim::GltfAsset demo = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  const anim::SkinAsset& skin = demo.skins[0];
  anim::SkeletonPose ref(skin.skeleton);
  std::map<uint32_t, int> frames;
  int deltas = 0;
  std::size_t delta_bytes = 0;
  float worst_rot = 0, worst_t = 0;
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (std::chrono::steady_clock::now() < deadline && (frames[0] < 120 || frames[1] < 120)) {
    const std::size_t n = u.receive(buf);
    if (n == 0) continue;
    const auto r = receiver.receive(std::span(buf, n));
    ASSERT_NE(r.outcome, proto::UdpReceiver::Outcome::kMalformed) << proto::to_string(r.error);
    ASSERT_NE(r.outcome, proto::UdpReceiver::Outcome::kWrongToken);
    if (r.header.encoding == proto::Encoding::kDelta) ++deltas, delta_bytes += n;
    if (r.outcome != proto::UdpReceiver::Outcome::kFrame) continue;
    ++frames[r.header.avatar_id];
    anim::update_pose(skin.skeleton, skin.clips[r.header.clip], r.header.sample_time, ref);
    for (std::size_t i = 0; i < ref.locals.size(); ++i) {
      worst_rot = std::max(worst_rot, anim::angle_between(r.locals[i].rotation, ref.locals[i].rotation));
      worst_t = std::max(worst_t, anim::length(r.locals[i].translation - ref.locals[i].translation));
    }
    u.send(receiver.make_ack());
  }
  EXPECT_GE(frames[0], 120);
  EXPECT_GE(frames[1], 120);
  EXPECT_GT(deltas, 200);  // acked frames become baselines
  EXPECT_LT(double(delta_bytes) / std::max(deltas, 1), 100.0);  // TRS_Q's POSE frame is 183 bytes
  // TRS_Q's bounds (PROTOCOL.md §6): 0.009 degrees; half a step of the demo's
  // 1.5 m box at 16 bits, 0.011 mm, per axis.
  EXPECT_LE(worst_rot * 180 / anim::kPi, 0.009f);
  EXPECT_LE(worst_t, 2e-5f);
  // The first ack again: a replay.
  u.send(hello);
  EXPECT_EQ(stranger.receive(buf), 0u);  // the stranger still gets nothing

  proto::ControlRequest stats_request;
  stats_request.type = proto::RequestType::kStats;
  ASSERT_TRUE(c.send_request(stats_request));
  auto stats = c.await_reply("stats", 2000ms, [](const client::Message&) {});
  ASSERT_TRUE(stats);
  const auto& udp = (*stats)["udp"];
  EXPECT_GE(udp["frames_sent"].get<uint64_t>(), uint64_t(frames[0] + frames[1]));
  EXPECT_GE(udp["datagrams_sent"].get<uint64_t>(), udp["frames_sent"].get<uint64_t>());
  EXPECT_GT(udp["bytes_sent"].get<uint64_t>(), 0u);
  EXPECT_EQ(udp["malformed"], 1);
  EXPECT_EQ(udp["wrong_token"], 1);
  EXPECT_EQ(udp["replayed"], 1);
}

TEST(ServerUdp, UdpSubscribeNeedsTheChannelAndTrsQ) {
  test::TestServer s(1, 60);  // no UDP port
  client::Connection c;
  auto r = subscribe_over_udp(c, s.port);
  ASSERT_FALSE(r);
  EXPECT_NE(r.error().message.find("udp_unavailable"), std::string::npos) << r.error().message;
  auto parsed = proto::parse_request(R"({"type":"subscribe","encoding":"MAT43_F32","udp":true})");
  EXPECT_FALSE(parsed);
  EXPECT_FALSE(proto::parse_request(R"({"type":"subscribe","udp":1})"));
  EXPECT_TRUE(proto::parse_request(R"({"type":"subscribe","udp":true})")->udp);
}

// The server-side --impair (tests): every datagram to the client passes
// through its own simulated link. With delay=250ms nothing can arrive sooner
// than 250 ms after the ack that binds the endpoint (the server sends only
// after it), frames do come after that, and loss=20% leaves about a fifth of
// the sequences missing (seeded). About 2 s.
TEST(ServerUdp, ImpairedSendPathDelaysAndDropsAsSpecified) {
  test::TestServer s(1, 60, [](server::ServerOptions& opt) {
    opt.udp_port = 0;
    opt.udp_impairment = *netsim::parse_impairment("delay=250ms,loss=20%,seed=4");
  });
  client::Connection c;
  auto reply = subscribe_over_udp(c, s.port);
  ASSERT_TRUE(reply) << reply.error().message;
  proto::UdpReceiver receiver(std::stoull((*reply)["udp"]["token"].get<std::string>(), nullptr, 16));
  for (bool got = false; !got;) {
    auto m = c.read(2000ms);
    ASSERT_TRUE(m);
    proto::SkeletonMessage sk;
    if (m->type == proto::MessageType::kSkeleton && proto::decode(m->body, sk))
      receiver.add_avatar(sk.avatar_id, proto::PoseLayout::from(sk)), got = true;
  }
  UdpClient u(s.udp_port);
  std::byte buf[proto::kMaxDatagramBytes + 1];
  const auto t0 = std::chrono::steady_clock::now();
  u.send(receiver.make_ack());
  std::size_t n = 0;
  while (n == 0 && std::chrono::steady_clock::now() - t0 < 1s) n = u.receive(buf);
  const auto first = std::chrono::steady_clock::now() - t0;
  ASSERT_GT(n, 0u) << "nothing within 1 s";
  EXPECT_GE(first, 250ms);
  EXPECT_LE(first, 750ms);  // the delay, a tick, and a loaded machine's slack
  std::set<uint32_t> sequences;
  uint32_t lowest = UINT32_MAX, highest = 0;
  for (const auto until = std::chrono::steady_clock::now() + 1500ms; std::chrono::steady_clock::now() < until;) {
    if (n > 0) {
      const auto r = receiver.receive(std::span(buf, n));
      if (r.outcome == proto::UdpReceiver::Outcome::kFrame) {
        sequences.insert(r.header.sequence);
        lowest = std::min(lowest, r.header.sequence), highest = std::max(highest, r.header.sequence);
        u.send(receiver.make_ack());
      }
    }
    n = u.receive(buf);
  }
  ASSERT_GT(sequences.size(), 30u);
  const double missing = 1.0 - double(sequences.size()) / double(highest - lowest + 1);
  EXPECT_GE(missing, 0.05);  // 20 %, and deltas whose baseline was lost wait for the next keyframe
  EXPECT_LE(missing, 0.45);  // 5 binomial sigmas over ~90 frames
}

// Root motion over UDP (PROTOCOL.md §12): demo-0 plays walk_forward with
// root_motion apply from the start; every frame's datagrams carry the world
// block, keyframes and deltas alike, and its z advances 1.2 m/s x the ticks
// between frames (the clip keys z = 1.2 t: anim/demo_avatar.cpp) across the
// loop wrap at 1 s, never back; the f32 rounding on the wire is < 1e-6 m.
TEST(ServerUdp, RootMovedFramesCarryTheWorldBlock) {
  test::TestServer s(
      1, 60, [](server::ServerOptions& opt) { opt.udp_port = 0; },
      [](std::vector<server::AvatarSpec>& specs) {
        specs[0].clip = "walk_forward";
        specs[0].root_motion = anim::RootMotionMode::kApply;
      });
  client::Connection c;
  auto reply = subscribe_over_udp(c, s.port);
  ASSERT_TRUE(reply) << reply.error().message;
  proto::UdpReceiver receiver(std::stoull((*reply)["udp"]["token"].get<std::string>(), nullptr, 16));
  for (bool got = false; !got;) {
    auto m = c.read(2000ms);
    ASSERT_TRUE(m);
    if (m->type != proto::MessageType::kSkeleton) continue;
    proto::SkeletonMessage sk;
    ASSERT_TRUE(proto::decode(m->body, sk));
    receiver.add_avatar(sk.avatar_id, proto::PoseLayout::from(sk));
    got = true;
  }
  UdpClient u(s.udp_port);
  u.send(receiver.make_ack());
  std::byte buf[proto::kMaxDatagramBytes + 1];
  std::vector<proto::PoseDatagramHeader> frames;
  int deltas = 0;
  const auto deadline = std::chrono::steady_clock::now() + 10s;
  while (std::chrono::steady_clock::now() < deadline && frames.size() < 90) {
    const std::size_t n = u.receive(buf);
    if (n == 0) continue;
    const auto r = receiver.receive(std::span(buf, n));
    ASSERT_NE(r.outcome, proto::UdpReceiver::Outcome::kMalformed) << proto::to_string(r.error);
    if (r.outcome != proto::UdpReceiver::Outcome::kFrame) continue;
    deltas += r.header.encoding == proto::Encoding::kDelta;
    frames.push_back(r.header);
    u.send(receiver.make_ack());
  }
  ASSERT_GE(frames.size(), 90u);
  EXPECT_GT(deltas, 0);
  bool wrapped = false;
  for (std::size_t i = 1; i < frames.size(); ++i) {
    const proto::PoseDatagramHeader &a = frames[i - 1], &b = frames[i];
    ASSERT_TRUE(b.root_moved()) << i;
    const double dz = double(b.world.translation.z) - double(a.world.translation.z);
    EXPECT_NEAR(dz, anim::kDemoStrideSpeed * double(b.tick - a.tick) / 60, 1e-5) << i;
    EXPECT_GT(dz, 0) << i;
    wrapped |= b.sample_time < a.sample_time;
  }
  EXPECT_TRUE(wrapped);
}
