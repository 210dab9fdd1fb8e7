// Scale-out over NATS (PROTOCOL.md §13), on loopback: a real nats-server
// (skipped when none is installed) on a free port, publishers and edge
// relays in-process. The reference for what an edge's client receives is
// what a direct client of the publisher receives: the same POSE bytes but
// for avatar_id, sequence numbers intact. Every wait is bounded; the
// nats-server process is killed when its holder goes.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <filesystem>
#include <functional>
#include <map>
#include <set>
#include <thread>

#include <boost/asio/ip/tcp.hpp>
#include <gtest/gtest.h>
#include <nats/nats.h>

#include "anim/rig_document.h"
#include "client/connection.h"
#include "proto/skeleton_message.h"
#include "server/nats_subjects.h"
#include "server/server_app.h"
#include "tests/support/scene_assets.h"
#include "tests/support/timing.h"

using namespace posecast;
using namespace std::chrono_literals;
namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;

namespace {

std::string find_nats_server() {
  std::string path = std::getenv("PATH") ? std::getenv("PATH") : "";
  path += ":/usr/sbin:/usr/local/sbin";
  for (std::size_t start = 0; start <= path.size();) {
    const std::size_t end = std::min(path.find(':', start), path.size());
    const std::filesystem::path candidate = std::filesystem::path(path.substr(start, end - start)) / "nats-server";
    if (::access(candidate.c_str(), X_OK) == 0) return candidate.string();
    start = end + 1;
  }
  return {};
}

uint16_t free_port() {
  asio::io_context io;
  asio::ip::tcp::acceptor a(io, asio::ip::tcp::endpoint(asio::ip::make_address("127.0.0.1"), 0));
  return a.local_endpoint().port();
}

bool accepts(uint16_t port) {
  asio::io_context io;
  asio::ip::tcp::socket s(io);
  boost::system::error_code ec;
  s.connect(asio::ip::tcp::endpoint(asio::ip::make_address("127.0.0.1"), port), ec);
  return !ec;
}

// nats-server -a 127.0.0.1 -p PORT, killed by stop() or the destructor.
struct NatsServer {
  std::string binary;
  uint16_t port = 0;
  pid_t pid = -1;
  explicit NatsServer(std::string b) : binary(std::move(b)), port(free_port()) {}
  ~NatsServer() { stop(); }
  bool start() {
    const std::string p = std::to_string(port);
    pid = ::fork();
    if (pid == 0) {
      // Its log would bury the test's: the test checks what it needs itself.
      const int null = ::open("/dev/null", O_WRONLY);
      ::dup2(null, 1);
      ::dup2(null, 2);
      ::execl(binary.c_str(), binary.c_str(), "-a", "127.0.0.1", "-p", p.c_str(), static_cast<char*>(nullptr));
      ::_exit(127);
    }
    for (const auto until = Clock::now() + 5s; Clock::now() < until; std::this_thread::sleep_for(20ms))
      if (accepts(port)) return true;
    return false;
  }
  void stop() {
    if (pid <= 0) return;
    ::kill(pid, SIGKILL);
    ::waitpid(pid, nullptr, 0);
    pid = -1;
  }
  std::string url() const { return "nats://127.0.0.1:" + std::to_string(port); }
};

// One posecast server in-process: a publisher of `count` demo avatars named
// PREFIX0…, or (count < 0) a relay of `scene`; `configure` may change the
// options (assets, forget_after) and `specs` replace the demo avatars.
struct Node {
  std::unique_ptr<server::ServerApp> app;
  std::thread thread;
  uint16_t port = 0;
  std::string nats_error;

  Node(const std::string& nats_url, const std::string& scene, int count, const std::string& prefix = "",
       const std::string& name = "", const std::function<void(server::ServerOptions&)>& configure = {},
       std::vector<server::AvatarSpec> specs = {}) {
    if (count > 0 && specs.empty()) specs = server::demo_scene(count);
    if (count > 0 && !prefix.empty())
      for (std::size_t i = 0; i < specs.size(); ++i) specs[i].name = prefix + std::to_string(i);
    auto loaded = server::load_scene(specs);
    EXPECT_TRUE(loaded);
    server::ServerOptions opt;
    opt.port = 0;
    opt.hz = 30;
    opt.handle_signals = false;
    opt.log_connections = false;
    opt.nats_url = nats_url;
    opt.nats_name = name;
    if (count > 0) opt.publish_scene = scene;
    else opt.relay = server::NatsRelayOptions{.scene = scene};
    if (configure) configure(opt);
    app = std::make_unique<server::ServerApp>(*loaded, opt);
    if (auto n = app->open_nats(); !n) {
      nats_error = n.error();
      return;
    }
    port = app->listen().value_or(0);
    EXPECT_NE(port, 0);
    thread = std::thread([this] { app->run(); });
  }
  void stop() {
    if (!thread.joinable()) return;
    app->request_stop();
    thread.join();
  }
  ~Node() { stop(); }
};

struct Frame {
  uint32_t sequence = 0;
  std::vector<std::byte> rest;  // the POSE body after avatar_id
};

// A TCP client subscribed to every avatar in TRS_Q; it keeps frames and
// SKELETONs by avatar name and the events it was sent.
struct Watcher {
  client::Connection c;
  std::map<uint32_t, std::string> names;  // id -> name, from SKELETONs
  std::map<std::string, std::vector<Frame>> frames;
  std::map<std::string, proto::SkeletonMessage> skeletons;  // the latest per name
  std::map<std::string, std::size_t> skeleton_count;
  std::map<std::string, std::size_t> skeleton_at;  // frames[name].size() when its latest SKELETON came
  std::map<std::string, std::size_t> removed_at;   // frames[name].size() when avatar_removed came
  std::vector<nlohmann::json> events;

  bool open(uint16_t port) {
    return c.connect("127.0.0.1", port, 2000ms) && c.handshake("nats-test", 2000ms) && subscribe();
  }
  bool subscribe() {
    proto::ControlRequest r;
    r.type = proto::RequestType::kSubscribe;
    return bool(c.send_request(r)) && bool(c.await_reply("subscribed", 2000ms, [&](const client::Message& m) { take(m); }));
  }
  void take(const client::Message& m) {
    if (m.type == proto::MessageType::kSkeleton) {
      proto::SkeletonMessage s;
      ASSERT_TRUE(proto::decode(m.body, s));
      names[s.avatar_id] = s.avatar_name;
      skeletons[s.avatar_name] = s;
      ++skeleton_count[s.avatar_name];
      skeleton_at[s.avatar_name] = count(s.avatar_name);
    } else if (m.type == proto::MessageType::kPose) {
      ASSERT_GE(m.body.size(), 8u);
      uint32_t id = 0, seq = 0;
      for (int i = 0; i < 4; ++i) id |= uint32_t(uint8_t(m.body[i])) << (8 * i), seq |= uint32_t(uint8_t(m.body[4 + i])) << (8 * i);
      ASSERT_TRUE(names.contains(id)) << "POSE before its SKELETON";
      frames[names[id]].push_back({seq, {m.body.begin() + 4, m.body.end()}});
    } else if (m.type == proto::MessageType::kControl) {
      auto j = proto::parse_reply(proto::control_text(m.body));
      if (j && (*j)["type"] == "event") {
        events.push_back(*j);
        if ((*j)["event"] == "avatar_removed") removed_at[(*j)["name"].get<std::string>()] = count((*j)["name"]);
      }
    }
  }
  // Reads until `done()` or the deadline; true if done.
  template <typename F>
  bool pump_until(F&& done, std::chrono::milliseconds timeout) {
    for (const auto until = Clock::now() + timeout; !done();) {
      const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now());
      if (left.count() <= 0) return false;
      auto m = c.read(std::min(left, std::chrono::milliseconds(100)));
      if (m) take(*m);
      else if (m.error().code != client::ClientErrorCode::kTimeout) return false;
    }
    return true;
  }
  std::size_t count(const std::string& name) const { return frames.contains(name) ? frames.at(name).size() : 0; }
  // The frames since the latest SKELETON of `name`: its current instance's.
  std::span<const Frame> current(const std::string& name) const {
    if (!frames.contains(name)) return {};
    const auto& f = frames.at(name);
    return std::span(f).subspan(std::min(f.size(), skeleton_at.contains(name) ? skeleton_at.at(name) : 0));
  }
  // Subscribes to one avatar and reads until its SKELETON (which follows the reply).
  bool subscribe_to(const std::string& name) {
    proto::ControlRequest r;
    r.type = proto::RequestType::kSubscribe;
    r.avatars = {false, {name}};
    const std::size_t seen = skeleton_count[name];
    return bool(c.send_request(r)) && bool(c.await_reply("subscribed", 2000ms, [&](const client::Message& m) { take(m); })) &&
           pump_until([&] { return skeleton_count[name] > seen; }, 2000ms);
  }
  // A request whose reply is `type`; the reply, or the error code.
  tl::expected<nlohmann::json, std::string> ask(const proto::ControlRequest& r, std::string_view type) {
    if (!c.send_request(r)) return tl::unexpected(std::string("send"));
    auto reply = c.await_reply(type, 5000ms, [&](const client::Message& m) { take(m); });
    if (!reply) return tl::unexpected(reply.error().server_code.empty() ? reply.error().message : reply.error().server_code);
    return *reply;
  }
  bool has_event(const std::string& event, const std::string& name) const {
    for (const auto& e : events)
      if (e["event"] == event && e["name"] == name) return true;
    return false;
  }
  nlohmann::json request(proto::RequestType type) {
    proto::ControlRequest r;
    r.type = type;
    EXPECT_TRUE(c.send_request(r));
    auto reply = c.await_reply(type == proto::RequestType::kList ? "avatars" : "stats", 2000ms, [&](const client::Message& m) { take(m); });
    EXPECT_TRUE(reply) << reply.error().message;
    return reply ? *reply : nlohmann::json();
  }
};

class Nats : public ::testing::Test {
 protected:
  void SetUp() override {
    const std::string binary = find_nats_server();
    if (binary.empty()) GTEST_SKIP() << "nats-server is not installed (apt-get install nats-server)";
    nats = std::make_unique<NatsServer>(binary);
    ASSERT_TRUE(nats->start()) << "nats-server did not accept on port " << nats->port;
  }
  std::unique_ptr<NatsServer> nats;
};

// Waits until the edge lists `total` avatars (relays learn them from frames).
bool wait_for_avatars(Watcher& w, std::size_t total) {
  for (const auto until = Clock::now() + 5s; Clock::now() < until; std::this_thread::sleep_for(50ms))
    if (w.request(proto::RequestType::kList)["total"] == total) return true;
  return false;
}

// The tick never waits on NATS: a tick that waited (libnats's reconnects and
// requests take hundreds of milliseconds) would skip a dozen 30 Hz deadlines
// or more. One or two late ticks are another test taking the CPU (ctest runs
// two at once on the 2-core CI machine).
void expect_tick_never_waited(Watcher& w) {
  if (!test::kTimingIsJudged) return;
  const nlohmann::json s = w.request(proto::RequestType::kStats);
  EXPECT_LE(s["late_ticks"].get<uint64_t>(), 2u);
  EXPECT_LE(s["skipped_ticks"].get<uint64_t>(), 2u);
}

}  // namespace

TEST_F(Nats, EdgeClientReceivesThePublishersBytesAndSequences) {
  Node pub(nats->url(), "scene", 2, "a-", "pub-a");
  ASSERT_EQ(pub.nats_error, "");
  Node edge(nats->url(), "scene", -1);
  ASSERT_EQ(edge.nats_error, "");
  Watcher at_edge, direct;
  ASSERT_TRUE(at_edge.c.connect("127.0.0.1", edge.port, 2000ms) && at_edge.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(at_edge, 2));
  const nlohmann::json list = at_edge.request(proto::RequestType::kList);
  EXPECT_EQ(list["relay"], "scene");
  for (const auto& a : list["avatars"]) {
    EXPECT_EQ(a["relay"]["server"], "pub-a");
    EXPECT_EQ(a["relay"]["stale"], false);
  }
  ASSERT_TRUE(at_edge.subscribe());
  ASSERT_TRUE(direct.open(pub.port));
  auto enough = [&] { return at_edge.count("a-0") >= 40 && at_edge.count("a-1") >= 40; };
  // Both clients read in turn; each frame is held by the server until read, latest wins.
  for (const auto until = Clock::now() + 5s; !enough() && Clock::now() < until;) {
    at_edge.pump_until([] { return false; }, 50ms);
    direct.pump_until([] { return false; }, 50ms);
  }
  ASSERT_TRUE(enough());
  for (const std::string name : {"a-0", "a-1"}) {
    // The SKELETON is the publisher's but for avatar_id.
    proto::SkeletonMessage e = at_edge.skeletons.at(name), d = direct.skeletons.at(name);
    e.avatar_id = d.avatar_id = 0;
    EXPECT_EQ(proto::measure(e), proto::measure(d));
    std::vector<std::byte> eb(proto::measure(e)), db(proto::measure(d));
    ASSERT_TRUE(proto::encode(e, eb) && proto::encode(d, db));
    EXPECT_EQ(eb, db) << name;
    std::map<uint32_t, const Frame*> reference;
    for (const Frame& f : direct.frames[name]) reference[f.sequence] = &f;
    std::size_t compared = 0;
    uint32_t previous = 0;
    for (const Frame& f : at_edge.frames[name]) {
      if (previous != 0) {
        EXPECT_TRUE(proto::sequence_newer(f.sequence, previous)) << name << " " << f.sequence;
      }
      previous = f.sequence;
      const auto it = reference.find(f.sequence);
      if (it == reference.end()) continue;
      EXPECT_EQ(f.rest, it->second->rest) << name << " sequence " << f.sequence;
      ++compared;
    }
    EXPECT_GE(compared, 20u) << name;
  }
  expect_tick_never_waited(direct);
}

// A publisher still surveying answers no `describe`: one that then gives way
// would have an edge asking in between take its description for the
// holder's (seen under load: relay_avatar_replaced server=pub-b2 in the test
// below). Requests for b-0 all through the duplicate's survey get one reply
// each, the holder's.
TEST_F(Nats, ASurveyingPublisherAnswersNoDescribe) {
  Node b(nats->url(), "scene", 1, "b-", "pub-b");
  ASSERT_EQ(b.nats_error, "");
  natsConnection* raw = nullptr;
  ASSERT_EQ(natsConnection_ConnectTo(&raw, nats->url().c_str()), NATS_OK);
  natsSubscription* replies_sub = nullptr;
  ASSERT_EQ(natsConnection_SubscribeSync(&replies_sub, raw, "test.describe.replies"), NATS_OK);
  std::atomic<bool> done{false};
  std::atomic<int> requests{0};
  std::thread asker([&] {
    while (!done.load()) {
      natsConnection_PublishRequest(raw, "posecast.scene.b-0.describe", "test.describe.replies", nullptr, 0);
      natsConnection_Flush(raw);
      requests.fetch_add(1);
    }
  });
  {
    Node duplicate(nats->url(), "scene", 1, "b-", "pub-b2");
    EXPECT_NE(duplicate.nats_error.find("\"pub-b\""), std::string::npos) << duplicate.nats_error;
  }
  done.store(true);
  asker.join();
  int replies = 0;
  for (natsMsg* m = nullptr; natsSubscription_NextMsg(&m, replies_sub, 300) == NATS_OK; natsMsg_Destroy(m)) ++replies;
  EXPECT_GT(replies, 0);
  EXPECT_LE(replies, requests.load());
  natsSubscription_Destroy(replies_sub);
  natsConnection_Destroy(raw);
}

TEST_F(Nats, TwoPublishersMergedByOneEdgeAndADuplicateRefused) {
  // The edge and its client first: each avatar then appears while the client watches.
  Node edge(nats->url(), "scene", -1);
  Watcher w;
  ASSERT_TRUE(w.c.connect("127.0.0.1", edge.port, 2000ms) && w.c.handshake("nats-test", 2000ms));
  EXPECT_EQ(w.request(proto::RequestType::kList)["total"], 0u);
  Node a(nats->url(), "scene", 2, "a-", "pub-a");
  Node b(nats->url(), "scene", 3, "b-", "pub-b");
  ASSERT_EQ(a.nats_error, "");
  ASSERT_EQ(b.nats_error, "");
  Node duplicate(nats->url(), "scene", 1, "b-", "pub-b2");
  EXPECT_NE(duplicate.nats_error.find("\"pub-b\""), std::string::npos) << duplicate.nats_error;
  EXPECT_NE(duplicate.nats_error.find("\"pub-b2\""), std::string::npos) << duplicate.nats_error;
  EXPECT_NE(duplicate.nats_error.find("\"b-0\""), std::string::npos) << duplicate.nats_error;
  ASSERT_TRUE(wait_for_avatars(w, 5));
  ASSERT_TRUE(w.pump_until([&] {
    for (const char* n : {"a-0", "a-1", "b-0", "b-1", "b-2"})
      if (!w.has_event("avatar_added", n)) return false;
    return true;
  }, 2s));
  std::set<std::string> servers;
  const nlohmann::json list = w.request(proto::RequestType::kList);
  for (const auto& av : list["avatars"])
    servers.insert(av["name"].get<std::string>().substr(0, 2) + av["relay"]["server"].get<std::string>());
  EXPECT_EQ(servers, (std::set<std::string>{"a-pub-a", "b-pub-b"}));
  ASSERT_TRUE(w.subscribe());
  EXPECT_TRUE(w.pump_until([&] {
    for (const char* n : {"a-0", "a-1", "b-0", "b-1", "b-2"})
      if (w.count(n) < 10) return false;
    return true;
  }, 5s));
}

TEST_F(Nats, PublisherGoneMakesItsAvatarsStaleAndARestartFresh) {
  auto pub = std::make_unique<Node>(nats->url(), "scene", 1, "a-", "pub-a");
  Node edge(nats->url(), "scene", -1);
  Watcher w;
  ASSERT_TRUE(w.c.connect("127.0.0.1", edge.port, 2000ms) && w.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(w, 1));
  ASSERT_TRUE(w.subscribe());
  ASSERT_TRUE(w.pump_until([&] { return w.count("a-0") >= 5; }, 3s));
  const auto stopped = Clock::now();
  pub->stop();
  pub.reset();
  ASSERT_TRUE(w.pump_until([&] { return w.has_event("avatar_stale", "a-0"); }, 3s));
  // The stated timeout (kRelayStale, 1 s) and its check period, with scheduling slack.
  const auto after = Clock::now() - stopped;
  EXPECT_GE(after, server::kRelayStale - 100ms);
  EXPECT_LE(after, server::kRelayStale + 1000ms);
  EXPECT_EQ(w.request(proto::RequestType::kList)["avatars"][0]["relay"]["stale"], true);
  const std::size_t before = w.count("a-0");
  pub = std::make_unique<Node>(nats->url(), "scene", 1, "a-", "pub-a");
  ASSERT_EQ(pub->nats_error, "");
  ASSERT_TRUE(w.pump_until([&] { return w.has_event("avatar_fresh", "a-0") && w.count("a-0") >= before + 5; }, 3s));
  EXPECT_EQ(w.request(proto::RequestType::kList)["avatars"][0]["relay"]["stale"], false);
}

TEST_F(Nats, NatsServerRestartResumesWithinSeconds) {
  Node pub(nats->url(), "scene", 1, "a-", "pub-a");
  Node edge(nats->url(), "scene", -1);
  Watcher w, direct;
  ASSERT_TRUE(w.c.connect("127.0.0.1", edge.port, 2000ms) && w.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(w, 1));
  ASSERT_TRUE(w.subscribe());
  ASSERT_TRUE(direct.open(pub.port));
  ASSERT_TRUE(w.pump_until([&] { return w.count("a-0") >= 5; }, 3s));
  nats->stop();
  std::this_thread::sleep_for(500ms);
  // Local clients of the publisher keep their stream while NATS is down.
  const std::size_t local = direct.count("a-0");
  ASSERT_TRUE(direct.pump_until([&] { return direct.count("a-0") >= local + 10; }, 2s));
  ASSERT_TRUE(nats->start());
  const auto restarted = Clock::now();
  const std::size_t before = w.count("a-0");
  ASSERT_TRUE(w.pump_until([&] { return w.count("a-0") >= before + 5; }, 5s)) << "no frames within 5 s of the restart";
  EXPECT_LE(Clock::now() - restarted, 4s);
  const nlohmann::json stats = direct.request(proto::RequestType::kStats);
  EXPECT_GE(stats["nats"]["reconnects"].get<uint64_t>(), 1u);
  EXPECT_GE(stats["nats"]["disconnects"].get<uint64_t>(), 1u);
  expect_tick_never_waited(direct);
}

// A hostile NATS peer: malformed frames on a real avatar's subject, frames of
// an avatar nobody describes, and a describe reply that is garbage. The edge
// drops and counts them, lists only the real avatar, and its client's bytes
// stay the publisher's.
TEST_F(Nats, EdgeDropsMalformedFramesAndDescriptions) {
  Node pub(nats->url(), "scene", 1, "a-", "pub-a");
  Node edge(nats->url(), "scene", -1);
  Watcher w, direct;
  ASSERT_TRUE(w.c.connect("127.0.0.1", edge.port, 2000ms) && w.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(w, 1));
  natsConnection* raw = nullptr;
  ASSERT_EQ(natsConnection_ConnectTo(&raw, nats->url().c_str()), NATS_OK);
  // Answers describe requests for "liar" with bytes that are no description.
  natsSubscription* liar = nullptr;
  ASSERT_EQ(natsConnection_Subscribe(&liar, raw, "posecast.scene.liar.describe", [](natsConnection* nc, natsSubscription*, natsMsg* m, void*) {
    const char junk[] = "\x05\x00\x00\x00{}{}{garbage";
    natsConnection_Publish(nc, natsMsg_GetReply(m), junk, sizeof junk);
    natsMsg_Destroy(m);
  }, nullptr), NATS_OK);
  ASSERT_TRUE(direct.open(pub.port));
  ASSERT_TRUE(direct.pump_until([&] { return direct.count("a-0") >= 1; }, 2s));
  const std::vector<std::byte> body = direct.frames["a-0"].back().rest;
  for (int round = 0; round < 10; ++round) {
    natsConnection_PublishString(raw, "posecast.scene.a-0.TRS_Q", "not a frame");
    // A POSE cut short: the header says more than comes.
    std::vector<std::byte> cut(8 + 4 + body.size() / 2);
    const uint32_t n = uint32_t(4 + body.size());
    for (int i = 0; i < 4; ++i) cut[i] = std::byte(uint8_t(n >> (8 * i)));
    cut[4] = std::byte(5);
    natsConnection_Publish(raw, "posecast.scene.a-0.TRS_Q", cut.data(), int(cut.size()));
    natsConnection_PublishString(raw, "posecast.scene.ghost.TRS_Q", "nobody describes me");
    natsConnection_PublishString(raw, "posecast.scene.liar.TRS_Q", "x");
    natsConnection_PublishString(raw, "posecast.scene.a.b.c.d", "five tokens");
    std::this_thread::sleep_for(20ms);
  }
  natsConnection_Flush(raw);
  std::this_thread::sleep_for(300ms);
  const nlohmann::json stats = w.request(proto::RequestType::kStats);
  EXPECT_GE(stats["nats"]["relay_rejected"].get<uint64_t>(), 20u);
  const nlohmann::json list = w.request(proto::RequestType::kList);
  ASSERT_EQ(list["total"], 1u);
  EXPECT_EQ(list["avatars"][0]["name"], "a-0");
  natsSubscription_Unsubscribe(liar);
  natsSubscription_Destroy(liar);
  natsConnection_Destroy(raw);
  // The real frames still pass, and still match.
  ASSERT_TRUE(w.subscribe());
  for (const auto until = Clock::now() + 3s; w.count("a-0") < 20 && Clock::now() < until;) {
    w.pump_until([] { return false; }, 50ms);
    direct.pump_until([] { return false; }, 50ms);
  }
  std::map<uint32_t, const Frame*> reference;
  for (const Frame& f : direct.frames["a-0"]) reference[f.sequence] = &f;
  std::size_t compared = 0;
  for (const Frame& f : w.frames["a-0"])
    if (const auto it = reference.find(f.sequence); it != reference.end()) {
      EXPECT_EQ(f.rest, it->second->rest);
      ++compared;
    }
  EXPECT_GE(compared, 5u);
}

namespace {

using Assets = test::SceneAssets;
using test::scene_edit;
using test::write_file;

// Pumps both clients in turn until `done` or the deadline (each holds the
// other's frames back otherwise: latest wins on the server).
template <typename F>
bool pump_both(Watcher& a, Watcher& b, F&& done, std::chrono::milliseconds timeout) {
  for (const auto until = Clock::now() + timeout; !done();) {
    if (Clock::now() >= until) return false;
    a.pump_until([] { return false; }, 30ms);
    b.pump_until([] { return false; }, 30ms);
  }
  return true;
}

// The edge's frames of one instance against the publisher's direct client's
// (the reference): same bytes but avatar_id for every sequence both hold,
// sequences strictly increasing. Returns how many were compared.
std::size_t compare_frames(std::span<const Frame> edge, std::span<const Frame> direct, const std::string& what) {
  std::map<uint32_t, const Frame*> reference;
  for (const Frame& f : direct) reference[f.sequence] = &f;
  std::size_t compared = 0;
  for (std::size_t i = 0; i < edge.size(); ++i) {
    if (i > 0) {
      EXPECT_TRUE(proto::sequence_newer(edge[i].sequence, edge[i - 1].sequence)) << what << " " << edge[i].sequence;
    }
    const auto it = reference.find(edge[i].sequence);
    if (it == reference.end()) continue;
    EXPECT_EQ(edge[i].rest, it->second->rest) << what << " sequence " << edge[i].sequence;
    ++compared;
  }
  return compared;
}

// The SKELETONs an edge and a publisher send for one avatar: equal but for avatar_id.
void expect_same_skeleton(proto::SkeletonMessage e, proto::SkeletonMessage d) {
  e.avatar_id = d.avatar_id = 0;
  std::vector<std::byte> eb(proto::measure(e)), db(proto::measure(d));
  ASSERT_TRUE(proto::encode(e, eb) && proto::encode(d, db));
  EXPECT_EQ(eb, db) << d.avatar_name;
}

bool listed(Watcher& w, const std::string& name) {
  const nlohmann::json list = w.request(proto::RequestType::kList);  // held: the loop reads into it
  for (const auto& a : list["avatars"])
    if (a["name"] == name) return true;
  return false;
}

}  // namespace

// Issue 15 item 1 (a, b): an avatar added on a publisher at run time is
// published and described like a start-up one; removed, it leaves every edge.
TEST_F(Nats, AvatarAddedAtRunTimeIsRelayedAndRemovedFromEveryEdge) {
  Node pub(nats->url(), "scene", 1, "a-", "pub-a");
  ASSERT_EQ(pub.nats_error, "");
  Node edge(nats->url(), "scene", -1);
  Watcher at_edge, direct;
  ASSERT_TRUE(at_edge.c.connect("127.0.0.1", edge.port, 2000ms) && at_edge.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(at_edge, 1));
  ASSERT_TRUE(direct.open(pub.port));
  ASSERT_TRUE(direct.ask(scene_edit(proto::RequestType::kAddAvatar, "guest"), "added"));
  // Every client of the edge hears of it, as on a simulating server.
  ASSERT_TRUE(at_edge.pump_until([&] { return at_edge.has_event("avatar_added", "guest"); }, 3s));
  EXPECT_EQ(at_edge.request(proto::RequestType::kList)["total"], 2u);
  // It answers describe: the publisher's SKELETON.
  natsConnection* raw = nullptr;
  ASSERT_EQ(natsConnection_ConnectTo(&raw, nats->url().c_str()), NATS_OK);
  natsMsg* reply = nullptr;
  ASSERT_EQ(natsConnection_Request(&reply, raw, "posecast.scene.guest.describe", nullptr, 0, 2000), NATS_OK);
  const auto described = server::decode_description({reinterpret_cast<const std::byte*>(natsMsg_GetData(reply)), std::size_t(natsMsg_GetDataLength(reply))});
  natsMsg_Destroy(reply);
  ASSERT_TRUE(described) << described.error();
  EXPECT_EQ(described->server, "pub-a");
  ASSERT_TRUE(direct.subscribe_to("guest"));
  ASSERT_TRUE(direct.skeletons.contains("guest"));
  expect_same_skeleton(described->skeleton, direct.skeletons.at("guest"));
  // Its frames reach the edge's subscriber byte for byte.
  ASSERT_TRUE(at_edge.subscribe_to("guest"));
  expect_same_skeleton(at_edge.skeletons.at("guest"), direct.skeletons.at("guest"));
  ASSERT_TRUE(pump_both(at_edge, direct, [&] { return at_edge.count("guest") >= 20; }, 5s));
  EXPECT_GE(compare_frames(at_edge.current("guest"), direct.current("guest"), "guest"), 10u);

  ASSERT_TRUE(direct.ask(scene_edit(proto::RequestType::kRemoveAvatar, "guest"), "removed"));
  ASSERT_TRUE(at_edge.pump_until([&] { return at_edge.removed_at.contains("guest"); }, 3s));
  // No frame after the event, and gone from list.
  at_edge.pump_until([] { return false; }, 300ms);
  EXPECT_EQ(at_edge.count("guest"), at_edge.removed_at.at("guest"));
  EXPECT_FALSE(listed(at_edge, "guest"));
  EXPECT_EQ(at_edge.request(proto::RequestType::kList)["total"], 1u);
  // Nobody describes it any more.
  EXPECT_NE(natsConnection_Request(&reply, raw, "posecast.scene.guest.describe", nullptr, 0, 300), NATS_OK);
  natsConnection_Destroy(raw);
  // Added again: a new avatar (a new id) on the edge, with frames.
  ASSERT_TRUE(direct.ask(scene_edit(proto::RequestType::kAddAvatar, "guest"), "added"));
  at_edge.events.clear();
  ASSERT_TRUE(at_edge.pump_until([&] { return at_edge.has_event("avatar_added", "guest"); }, 3s));
  EXPECT_TRUE(listed(at_edge, "guest"));
  expect_tick_never_waited(direct);
}

// Issue 15 item 1 (c): a reload that changes the skeleton reaches the edge's
// subscribers as on the publisher: avatar_reloaded, the new SKELETON, then
// frames of it.
TEST_F(Nats, ReloadWithAnotherSkeletonIsRedescribedOnTheEdge) {
  Assets assets;
  Node pub(nats->url(), "scene", 1, "a-", "pub-a", [&](server::ServerOptions& o) { o.assets = assets.dir; });
  ASSERT_EQ(pub.nats_error, "");
  Node edge(nats->url(), "scene", -1);
  Watcher at_edge, direct;
  ASSERT_TRUE(direct.open(pub.port));
  ASSERT_TRUE(direct.ask(scene_edit(proto::RequestType::kAddAvatar, "guest", "rig.glb"), "added"));
  ASSERT_TRUE(direct.subscribe_to("guest"));
  ASSERT_TRUE(at_edge.c.connect("127.0.0.1", edge.port, 2000ms) && at_edge.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(at_edge, 2));
  ASSERT_TRUE(at_edge.subscribe_to("guest"));
  const uint32_t edge_id = at_edge.skeletons.at("guest").avatar_id;
  const std::size_t joints_before = at_edge.skeletons.at("guest").joints.size();
  ASSERT_TRUE(pump_both(at_edge, direct, [&] { return at_edge.count("guest") >= 5; }, 3s));

  // The file changes: the demo humanoid under the same name.
  write_file(assets.dir / "rig.glb", anim::write_glb(anim::make_demo_humanoid()));
  ASSERT_TRUE(direct.ask(scene_edit(proto::RequestType::kReload, "guest"), "reloaded"));
  ASSERT_TRUE(pump_both(at_edge, direct, [&] {
    return at_edge.skeleton_count["guest"] >= 2 && direct.skeleton_count["guest"] >= 2 && at_edge.current("guest").size() >= 20;
  }, 5s));
  EXPECT_TRUE(at_edge.has_event("avatar_reloaded", "guest"));
  const proto::SkeletonMessage& now = at_edge.skeletons.at("guest");
  EXPECT_EQ(now.avatar_id, edge_id);  // same id, as a reload on a simulating server
  EXPECT_NE(now.joints.size(), joints_before);
  expect_same_skeleton(now, direct.skeletons.at("guest"));
  EXPECT_GE(compare_frames(at_edge.current("guest"), direct.current("guest"), "reloaded guest"), 10u);
}

// Issue 15 item 2: a publisher restarted at once (not yet stale on the edge)
// with another skeleton under the same name is re-described, not rejected.
TEST_F(Nats, RestartedPublisherWithAnotherSkeletonIsRedescribed) {
  auto pub = std::make_unique<Node>(nats->url(), "scene", 1, "r-", "pub-a");
  ASSERT_EQ(pub->nats_error, "");
  Node edge(nats->url(), "scene", -1);
  Watcher at_edge;
  ASSERT_TRUE(at_edge.c.connect("127.0.0.1", edge.port, 2000ms) && at_edge.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(at_edge, 1));
  const std::string name = "r-0";
  ASSERT_TRUE(at_edge.subscribe_to(name));
  const std::size_t joints_before = at_edge.skeletons.at(name).joints.size();
  ASSERT_TRUE(at_edge.pump_until([&] { return at_edge.count(name) >= 5; }, 3s));
  pub->stop();
  pub.reset();
  server::AvatarSpec other;
  other.name = name;
  other.file = "builtin:random";
  other.joints = 12;
  pub = std::make_unique<Node>(nats->url(), "scene", 1, "", "pub-b", nullptr, std::vector{other});
  ASSERT_EQ(pub->nats_error, "");
  Watcher direct;
  ASSERT_TRUE(direct.open(pub->port));
  ASSERT_TRUE(pump_both(at_edge, direct, [&] { return at_edge.skeleton_count[name] >= 2 && at_edge.current(name).size() >= 20; }, 5s));
  EXPECT_TRUE(at_edge.has_event("avatar_reloaded", name));
  EXPECT_EQ(at_edge.skeletons.at(name).joints.size(), 12u);
  EXPECT_NE(joints_before, 12u);
  expect_same_skeleton(at_edge.skeletons.at(name), direct.skeletons.at(name));
  EXPECT_GE(compare_frames(at_edge.current(name), direct.current(name), "restarted"), 10u);
  const nlohmann::json list = at_edge.request(proto::RequestType::kList);
  EXPECT_EQ(list["total"], 1u);
  EXPECT_EQ(list["avatars"][0]["relay"]["server"], "pub-b");
}

// A publisher gone for good: its avatars go stale, then leave the edge after
// forget_after (here shortened) with avatar_removed.
TEST_F(Nats, DeadPublishersAvatarsAreRemovedAfterTheForgetTimeout) {
  constexpr auto kForget = 1500ms;
  auto pub = std::make_unique<Node>(nats->url(), "scene", 1, "a-", "pub-a");
  Node edge(nats->url(), "scene", -1, "", "", [&](server::ServerOptions& o) { o.relay->forget_after = kForget; });
  Watcher w;
  ASSERT_TRUE(w.c.connect("127.0.0.1", edge.port, 2000ms) && w.c.handshake("nats-test", 2000ms));
  ASSERT_TRUE(wait_for_avatars(w, 1));
  ASSERT_TRUE(w.subscribe());
  ASSERT_TRUE(w.pump_until([&] { return w.count("a-0") >= 5; }, 3s));
  const auto stopped = Clock::now();
  pub->stop();
  pub.reset();
  ASSERT_TRUE(w.pump_until([&] { return w.has_event("avatar_stale", "a-0"); }, 3s));
  ASSERT_TRUE(w.pump_until([&] { return w.removed_at.contains("a-0"); }, 5s));
  EXPECT_GE(Clock::now() - stopped, kForget);  // never early (a lower bound only: the machine is noisy)
  EXPECT_EQ(w.request(proto::RequestType::kList)["total"], 0u);
  // Back later: a new avatar.
  w.events.clear();
  pub = std::make_unique<Node>(nats->url(), "scene", 1, "a-", "pub-a");
  ASSERT_TRUE(w.pump_until([&] { return w.has_event("avatar_added", "a-0"); }, 3s));
}

// Issue 15 item 3: two publishers of one name starting at once; the later
// started (by start time, then server id) refuses, naming both. Three rounds,
// each on its own scene.
TEST_F(Nats, TwoPublishersStartingAtOnceOneRefuses) {
  for (int round = 0; round < 3; ++round) {
    const std::string scene = "race" + std::to_string(round);
    std::unique_ptr<Node> x, y;
    std::thread tx([&] { x = std::make_unique<Node>(nats->url(), scene, 1, "d-", "pub-x"); });
    std::thread ty([&] { y = std::make_unique<Node>(nats->url(), scene, 1, "d-", "pub-y"); });
    tx.join();
    ty.join();
    EXPECT_NE(x->nats_error.empty(), y->nats_error.empty()) << "round " << round << ": x \"" << x->nats_error << "\", y \"" << y->nats_error << "\"";
    const std::string& error = x->nats_error.empty() ? y->nats_error : x->nats_error;
    EXPECT_NE(error.find("\"pub-x\""), std::string::npos) << error;
    EXPECT_NE(error.find("\"pub-y\""), std::string::npos) << error;
    EXPECT_NE(error.find("\"d-0\""), std::string::npos) << error;
  }
}

TEST(NatsSubjects, FrameSubjectsSplitIntoCheckedTokens) {
  const auto s = server::split_frame_subject("posecast.world.demo-0.TRS_Q");
  ASSERT_TRUE(s);
  EXPECT_EQ(s->scene, "world");
  EXPECT_EQ(s->avatar, "demo-0");
  EXPECT_EQ(s->encoding, "TRS_Q");
  for (const char* bad : {"posecast.world.demo-0", "posecast.world.demo-0.TRS_Q.x", "other.world.a.TRS_Q", "posecast..a.TRS_Q",
                          "posecast.world.a b.TRS_Q", "posecast.world.*.TRS_Q", ""})
    EXPECT_FALSE(server::split_frame_subject(bad)) << bad;
  EXPECT_FALSE(server::is_subject_token(std::string(server::kMaxSubjectToken + 1, 'a')));
  EXPECT_TRUE(server::is_subject_token(std::string(server::kMaxSubjectToken, 'a')));
  for (std::size_t k = 0; k < server::kStreamKinds; ++k)
    EXPECT_EQ(server::parse_subject_token(server::subject_token(server::StreamKind(k))), server::StreamKind(k));
  EXPECT_FALSE(server::parse_subject_token("describe"));
}

// Every truncation of a valid describe reply is an error, never a crash.
TEST(NatsSubjects, DescriptionValidationAtEveryLength) {
  auto loaded = server::load_scene(server::demo_scene(1));
  ASSERT_TRUE(loaded);
  server::AvatarSim a(0, (*loaded)[0]);
  const server::AvatarDescription d{.server = "east", .server_id = "0123456789abcdef", .avatar = "demo-0", .hz = 30,
                                    .kinds = {server::StreamKind::kTrsQ}, .skeleton = {}};
  const std::vector<std::byte> payload = server::encode_description(d, *a.skeleton_message());
  const auto back = server::decode_description(payload);
  ASSERT_TRUE(back) << back.error();
  EXPECT_EQ(back->server, "east");
  EXPECT_EQ(back->skeleton.avatar_name, "demo-0");
  EXPECT_EQ(back->kinds, d.kinds);
  for (std::size_t n = 0; n < payload.size(); ++n)
    EXPECT_FALSE(server::decode_description(std::span(payload).first(n))) << n;
  std::vector<std::byte> longer = payload;
  longer.push_back(std::byte(0));
  EXPECT_FALSE(server::decode_description(longer));
  std::vector<std::byte> huge = payload;
  huge[3] = std::byte(0x7f);  // json_bytes far past the limit
  EXPECT_FALSE(server::decode_description(huge));
}

// Every truncation of a notice is an error, never a crash; so are wrong
// types, a generation past u32 and a notice over kMaxNoticeBytes.
TEST(NatsSubjects, NoticeValidation) {
  const server::AvatarNotice n{.server = "east", .server_id = "0123456789abcdef", .generation = 7};
  const std::string text = server::encode_notice(n);
  const auto bytes = std::as_bytes(std::span(text));
  const auto back = server::decode_notice(bytes);
  ASSERT_TRUE(back) << back.error();
  EXPECT_EQ(back->server, "east");
  EXPECT_EQ(back->server_id, "0123456789abcdef");
  EXPECT_EQ(back->generation, 7u);
  for (std::size_t k = 0; k < bytes.size(); ++k) EXPECT_FALSE(server::decode_notice(bytes.first(k))) << k;
  for (const char* bad : {R"({"server":"e","server_id":"x","generation":4294967296})", R"({"server":"e","server_id":"x","generation":-1})",
                          R"({"server":1,"server_id":"x","generation":1})", R"({"server":"e","generation":1})", "[]"})
    EXPECT_FALSE(server::decode_notice(std::as_bytes(std::span(std::string_view(bad))))) << bad;
  const std::string huge = R"({"server":")" + std::string(server::kMaxNoticeBytes, 'a') + R"(","server_id":"x","generation":1})";
  EXPECT_FALSE(server::decode_notice(std::as_bytes(std::span(huge))));
}
