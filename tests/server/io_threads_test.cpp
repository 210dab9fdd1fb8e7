// --io-threads (issue 14 item 2): the fan-out's socket writes spread over a
// ThreadTeam. The team itself (every part once per round, its writes seen
// after the join), the option's range, and the whole server on 127.0.0.1
// port 0 with several writer threads: every client gets every avatar's
// frames in sequence, and a batch a socket cannot take at once goes on
// whole, its stream never torn. Bounded: a few seconds of frames each.
#include <dirent.h>
#include <sys/socket.h>

#include <chrono>
#include <fstream>
#include <map>
#include <set>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "client/connection.h"
#include "proto/pose_frame.h"
#include "server/server_app.h"
#include "server/thread_team.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace posecast::server;
using namespace std::chrono_literals;

namespace {

// The names of this process's threads (/proc/self/task/*/comm).
std::set<std::string> thread_names() {
  std::set<std::string> names;
  DIR* d = ::opendir("/proc/self/task");
  if (d == nullptr) return names;
  while (const dirent* e = ::readdir(d)) {
    if (e->d_name[0] == '.') continue;
    std::ifstream comm(std::string("/proc/self/task/") + e->d_name + "/comm");
    std::string name;
    if (std::getline(comm, name)) names.insert(name);
  }
  ::closedir(d);
  return names;
}

proto::ControlRequest subscribe_all(proto::Encoding encoding = proto::Encoding::kTrsQ,
                                    proto::Space space = proto::Space::kLocal) {
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars = {true, {}};
  sub.encoding = encoding;
  sub.space = space;
  return sub;
}

// Connects every client, each subscribed to every avatar in TRS_Q.
void connect_subscribed(std::vector<client::Connection>& clients, uint16_t port, const std::string& name) {
  for (std::size_t c = 0; c < clients.size(); ++c) {
    ASSERT_TRUE(clients[c].connect("127.0.0.1", port, 2000ms));
    ASSERT_TRUE(clients[c].handshake(name + std::to_string(c), 2000ms));
    ASSERT_TRUE(clients[c].send_request(subscribe_all()));
  }
}

// Checks one client's frames per avatar: sequences and ticks grow
// (CONVENTIONS.md 8); returns the sequence gaps, which the server must have
// counted as dropped.
uint64_t check_in_sequence(const std::map<uint32_t, std::vector<proto::PoseHeader>>& frames, const std::string& who) {
  uint64_t gaps = 0;
  for (const auto& [id, f] : frames) {
    for (std::size_t i = 1; i < f.size(); ++i) {
      const auto step = int32_t(f[i].sequence - f[i - 1].sequence);  // serial arithmetic: backwards is negative
      EXPECT_GT(step, 0) << who << " avatar " << id << " frame " << i;
      if (step > 0) gaps += uint64_t(step - 1);
      EXPECT_GT(f[i].tick, f[i - 1].tick) << who << " avatar " << id << " frame " << i;
    }
  }
  return gaps;
}

}  // namespace

// Every part runs once per round, part 0 on the caller and the others on
// the team's threads, and what each part wrote is the caller's to read once
// run() returns (ThreadSanitizer checks the ordering in ./dev test).
TEST(ThreadTeam, EveryPartRunsOncePerRoundAndTheJoinSeesItsWrites) {
  constexpr int kParts = 4;
  struct alignas(64) Slot {
    uint64_t round = 0, runs = 0;
    std::thread::id thread;
  };
  std::vector<Slot> slots(kParts);
  ThreadTeam team(kParts, "team-test");
  ASSERT_EQ(team.size(), kParts);
  team.start();
  uint64_t round = 0;
  auto part = [&](std::size_t k) {
    slots[k].round = round;  // plain writes: the release and the join order them
    ++slots[k].runs;
    slots[k].thread = std::this_thread::get_id();
  };
  for (round = 1; round <= 500; ++round) {
    team.run(part);
    for (int k = 0; k < kParts; ++k) ASSERT_EQ(slots[k].round, round) << "part " << k;
  }
  for (int k = 0; k < kParts; ++k) EXPECT_EQ(slots[k].runs, 500u) << "part " << k;
  EXPECT_EQ(slots[0].thread, std::this_thread::get_id());
  std::set<std::thread::id> threads;
  for (const Slot& s : slots) threads.insert(s.thread);
  EXPECT_EQ(threads.size(), std::size_t(kParts));
  EXPECT_TRUE(thread_names().contains("team-test3"));
  team.stop();
  team.stop();  // idempotent
  EXPECT_FALSE(thread_names().contains("team-test3"));
  team.run(part);  // stopped: every part on the caller, none waited for
  for (int k = 0; k < kParts; ++k) {
    EXPECT_EQ(slots[k].runs, 501u) << "part " << k;
    EXPECT_EQ(slots[k].thread, std::this_thread::get_id()) << "part " << k;
  }

  ThreadTeam alone(1, "team-test");  // one part: on the caller, no thread, no start() needed
  std::size_t ran = 99;
  auto only = [&](std::size_t k) { ran = k; };
  alone.run(only);
  EXPECT_EQ(ran, 0u);
}

TEST(IoThreads, ThreadCountOutOfRangeIsAnError) {
  for (int bad : {0, -1, kMaxIoThreads + 1}) {
    const auto r = check_io_threads(bad);
    ASSERT_FALSE(r) << bad;
    EXPECT_NE(r.error().find(std::to_string(bad)), std::string::npos) << r.error();
    EXPECT_NE(r.error().find(std::to_string(kMaxIoThreads)), std::string::npos) << r.error();
  }
  EXPECT_EQ(check_io_threads(1).value_or(0), 1);
  EXPECT_EQ(check_io_threads(kMaxIoThreads).value_or(0), kMaxIoThreads);
  // An embedding's ServerOptions: listen() refuses it before opening a port.
  auto loaded = load_scene(demo_scene(1));
  ASSERT_TRUE(loaded);
  ServerOptions opt;
  opt.port = 0;
  opt.handle_signals = false;
  opt.io_threads = kMaxIoThreads + 1;
  ServerApp app(*loaded, opt);
  const auto port = app.listen();
  ASSERT_FALSE(port);
  EXPECT_NE(port.error().find("io_threads"), std::string::npos) << port.error();
}

// Six clients on three writers (two each): every client gets
// every avatar's frames in sequence, whichever thread wrote them, with every
// gap counted as a drop, and the stats reply and the thread names say how
// many writers there are.
TEST(IoThreads, EveryClientGetsEveryAvatarInSequence) {
  constexpr int kAvatars = 5, kClients = 6;
  constexpr std::size_t kFrames = 20;
  test::TestServer s(kAvatars, 60, [](ServerOptions& o) { o.io_threads = 3; });
  std::vector<client::Connection> clients(kClients);
  ASSERT_NO_FATAL_FAILURE(connect_subscribed(clients, s.port, "io-threads-test-"));
  std::vector<std::map<uint32_t, std::vector<proto::PoseHeader>>> frames(kClients);
  const auto enough = [&](int c) {
    if (frames[c].size() < std::size_t(kAvatars)) return false;
    for (const auto& [id, f] : frames[c])
      if (f.size() < kFrames) return false;
    return true;
  };
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  for (bool all = false; !all && std::chrono::steady_clock::now() < deadline;) {
    all = true;
    for (int c = 0; c < kClients; ++c) {
      if (enough(c)) continue;
      all = false;
      auto m = clients[c].read(200ms);
      if (!m || m->type != proto::MessageType::kPose) continue;
      auto h = proto::decode_pose_header(m->body);
      ASSERT_TRUE(h);
      frames[c][h->avatar_id].push_back(*h);
    }
  }
  uint64_t gaps = 0, received = 0;
  for (int c = 0; c < kClients; ++c) {
    ASSERT_TRUE(enough(c)) << "client " << c;
    for (const auto& [id, f] : frames[c]) received += f.size();
    gaps += check_in_sequence(frames[c], "client " + std::to_string(c));
  }
  const uint64_t dropped = s.app->stats().dropped_frames.load();
  EXPECT_LE(gaps, dropped);
  EXPECT_LE(dropped, received / 10);
  proto::ControlRequest stats;
  stats.type = proto::RequestType::kStats;
  ASSERT_TRUE(clients[0].send_request(stats));
  auto st = clients[0].await_reply("stats", 3000ms, [](const client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  EXPECT_EQ((*st)["io_threads"], 3);
  // Six sendmsg calls and more per round: the rounds took time, and their percentiles are in order.
  const auto& sr = (*st)["since_reset"];
  EXPECT_GT(sr["fanout_us_max"].get<double>(), 0);
  EXPECT_LE(sr["fanout_us_p50"].get<double>(), sr["fanout_us_p99"].get<double>());
  EXPECT_LE(sr["fanout_us_p99"].get<double>(), sr["fanout_us_max"].get<double>());
  const auto names = thread_names();
  EXPECT_TRUE(names.contains("posecast-io1"));
  EXPECT_TRUE(names.contains("posecast-io2"));
  EXPECT_FALSE(names.contains("posecast-io3"));
}

// A client on the writer thread stops reading while the server streams it
// large frames: its socket fills, so a batch goes partly out on the writer
// and the rest through the I/O thread's asynchronous write. When it reads
// again its stream is whole (every message a valid frame, in sequence) and
// the server counted the frames it replaced; the client on the I/O thread
// was streamed to all along.
TEST(IoThreads, ABatchTheSocketCannotTakeGoesOnWhole) {
  constexpr int kAvatars = 8;
  test::TestServer s(kAvatars, 60, [](ServerOptions& o) { o.io_threads = 2; });
  // While both have a batch, the reader's is the I/O thread's share and the stalled one's the writer's.
  client::Connection reader, stalled;
  ASSERT_TRUE(reader.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(reader.handshake("io-threads-reader", 2000ms));
  ASSERT_TRUE(stalled.connect("127.0.0.1", s.port, 2000ms));
  stalled.set_receive_buffer(16 * 1024);
  ASSERT_TRUE(stalled.handshake("io-threads-stalled", 2000ms));
  ASSERT_TRUE(reader.send_request(subscribe_all()));
  // About 1.1 KB per avatar per frame: ~0.5 MB/s, past the socket buffers in a fraction of the time below.
  ASSERT_TRUE(stalled.send_request(subscribe_all(proto::Encoding::kMat43F32, proto::Space::kModel)));

  std::map<uint32_t, std::vector<proto::PoseHeader>> read_frames, stalled_frames;
  const auto stall_end = std::chrono::steady_clock::now() + 1500ms;
  while (std::chrono::steady_clock::now() < stall_end) {
    auto m = reader.read(200ms);
    if (!m || m->type != proto::MessageType::kPose) continue;
    auto h = proto::decode_pose_header(m->body);
    ASSERT_TRUE(h);
    read_frames[h->avatar_id].push_back(*h);
  }
  const uint64_t dropped_during_stall = s.app->stats().dropped_frames.load();
  EXPECT_GT(dropped_during_stall, 0u) << "the stalled client's socket should have filled";
  std::size_t reader_frames = 0;
  for (const auto& [id, f] : read_frames) reader_frames += f.size();
  // 90 ticks went by for each of 8 avatars; a loaded machine may skip some.
  EXPECT_GE(reader_frames, std::size_t(kAvatars) * 20) << "the reading client must not wait for the stalled one";
  check_in_sequence(read_frames, "reader");

  const auto read_end = std::chrono::steady_clock::now() + 1000ms;
  std::size_t poses = 0;
  while (std::chrono::steady_clock::now() < read_end) {
    auto m = stalled.read(500ms);
    ASSERT_TRUE(m) << "the stalled client's stream: " << m.error().message;
    if (m->type != proto::MessageType::kPose) continue;
    auto h = proto::decode_pose_header(m->body);
    ASSERT_TRUE(h) << "frame " << poses;
    stalled_frames[h->avatar_id].push_back(*h);
    ++poses;
  }
  EXPECT_GE(poses, std::size_t(kAvatars) * 10);
  check_in_sequence(stalled_frames, "stalled");
}

// A client on a writer's share resets its connection while it is streamed
// to: the server closes it (its read or the writer's next write finds the
// reset; the close is the I/O thread's either way), and the other clients go
// on in sequence.
TEST(IoThreads, AResetOnAWriterClosesThatClientOnly) {
  constexpr int kAvatars = 4, kClients = 4;
  test::TestServer s(kAvatars, 60, [](ServerOptions& o) { o.io_threads = 2; });
  std::vector<client::Connection> clients(kClients);
  ASSERT_NO_FATAL_FAILURE(connect_subscribed(clients, s.port, "io-threads-reset-"));
  for (int c = 0; c < kClients; ++c) ASSERT_TRUE(clients[c].read(2000ms)) << "client " << c;
  // The last of the shares is a writer thread's: an abortive close (RST) there.
  const linger abort_on_close{1, 0};
  ASSERT_EQ(::setsockopt(clients[kClients - 1].native_handle(), SOL_SOCKET, SO_LINGER, &abort_on_close, sizeof abort_on_close), 0);
  clients[kClients - 1].close();
  std::vector<std::map<uint32_t, std::vector<proto::PoseHeader>>> frames(kClients - 1);
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  while (std::chrono::steady_clock::now() < deadline &&
         (s.app->stats().clients.load() != uint32_t(kClients - 1) || frames[0][0].size() < 20)) {
    for (int c = 0; c < kClients - 1; ++c) {
      auto m = clients[c].read(200ms);
      if (!m || m->type != proto::MessageType::kPose) continue;
      auto h = proto::decode_pose_header(m->body);
      ASSERT_TRUE(h);
      frames[c][h->avatar_id].push_back(*h);
    }
  }
  EXPECT_EQ(s.app->stats().clients.load(), uint32_t(kClients - 1));
  for (int c = 0; c < kClients - 1; ++c) {
    EXPECT_EQ(frames[c].size(), std::size_t(kAvatars)) << "client " << c;
    check_in_sequence(frames[c], "client " + std::to_string(c));
  }
}
