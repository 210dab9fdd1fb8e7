// The tick and the tick -> I/O hand-off allocate nothing in steady state,
// blending included:
// global operator new is counted while a server streams to a subscribed
// client (read by a raw socket loop that itself never allocates).
#include <poll.h>
#include <sys/socket.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <new>
#include <thread>

#include <gtest/gtest.h>

#include "client/connection.h"
#include "server/server_app.h"

namespace {
std::atomic<uint64_t> g_allocations{0};
}

// These replace the global operators (malloc underneath, free in delete), which
// GCC's -Wmismatched-new-delete cannot tell from a real mismatch.
#pragma GCC diagnostic ignored "-Wmismatched-new-delete"

void* operator new(std::size_t n) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::malloc(n ? n : 1)) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n) { return operator new(n); }
void* operator new(std::size_t n, std::align_val_t a) {
  g_allocations.fetch_add(1, std::memory_order_relaxed);
  if (void* p = std::aligned_alloc(std::size_t(a), (n + std::size_t(a) - 1) / std::size_t(a) * std::size_t(a))) return p;
  throw std::bad_alloc();
}
void* operator new[](std::size_t n, std::align_val_t a) { return operator new(n, a); }
void operator delete(void* p) noexcept { std::free(p); }
void operator delete[](void* p) noexcept { std::free(p); }
void operator delete(void* p, std::size_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t) noexcept { std::free(p); }
void operator delete(void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::align_val_t) noexcept { std::free(p); }
void operator delete(void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }
void operator delete[](void* p, std::size_t, std::align_val_t) noexcept { std::free(p); }

using namespace posecast;
using namespace std::chrono_literals;

TEST(ServerAllocation, TickAndFanOutAllocateNothingInSteadyState) {
  auto loaded = server::load_scene(server::demo_scene(8));
  ASSERT_TRUE(loaded);
  server::ServerOptions opt;
  opt.port = 0;
  opt.hz = 60;
  opt.handle_signals = false;
  opt.log_connections = false;
  // Two I/O threads (issue 14 item 2) and a second client, which the
  // round-robin gives to the writer thread: the writers' release and join,
  // and their write lists, allocate nothing either.
  opt.io_threads = 2;
  server::ServerApp app(*loaded, opt);
  const uint16_t port = *app.listen();
  std::thread io([&] { app.run(); });

  client::Connection c, c2;
  ASSERT_TRUE(c.connect("127.0.0.1", port, 2000ms));
  ASSERT_TRUE(c.handshake("alloc-test", 2000ms));
  ASSERT_TRUE(c2.connect("127.0.0.1", port, 2000ms));
  ASSERT_TRUE(c2.handshake("alloc-test-2", 2000ms));
  {
    proto::ControlRequest sub;
    sub.type = proto::RequestType::kSubscribe;
    sub.avatars = {true, {}};
    ASSERT_TRUE(c2.send_request(sub));
  }
  for (const char* enc : {"TRS_Q", "MAT43_F32"}) {  // two streams per avatar, both encoded every tick
    proto::ControlRequest sub;
    sub.type = proto::RequestType::kSubscribe;
    proto::parse_encoding(enc, sub.encoding);
    sub.space = sub.encoding == proto::Encoding::kMat43F32 ? proto::Space::kPalette : proto::Space::kLocal;
    if (std::string(enc) == "MAT43_F32") {
      sub.avatars = {false, {"demo-0", "demo-1"}};
      sub.fill = true;  // their lod 4 below: sampled ahead, the ticks between interpolated
    }
    ASSERT_TRUE(c.send_request(sub));
  }
  // Blending in steady state too (issue 13): masked layers, a crossfade that
  // outlasts the measurement, an additive layer, a rate ramp; root motion
  // applied under masked layers (its deltas across loop wraps, the in-place
  // removal and the world block in every frame); level-of-detail fill of
  // both (lod 4, a fill subscription: sampling ahead, interpolating).
  for (const char* text : {
           R"({"type":"set","avatar":"demo-0","lod":4,"root_motion":"apply","layers":[{"clip":"walk_forward","mask":"lower_body"},{"clip":"wave","mask":"upper_body"}]})",
           R"({"type":"set","avatar":"demo-1","lod":4,"clip":"wave","fade":30})",
           R"({"type":"set","avatar":"demo-2","layers":[{"clip":"walk"},{"clip":"wave","weight":0.5,"additive":true}]})",
           R"({"type":"set","avatar":"demo-3","rate":2,"ramp":30})"}) {
    auto set = proto::parse_request(text);
    ASSERT_TRUE(set) << text;
    ASSERT_TRUE(c.send_request(*set));
  }
  // Drain the sockets without allocating: a fixed buffer and poll.
  std::atomic<bool> stop{false};
  std::atomic<uint64_t> received{0}, received2{0};
  const auto drain = [&stop](int fd, std::atomic<uint64_t>& bytes) {
    return std::thread([&stop, fd, &bytes] {
      static thread_local char sink[1 << 16];
      pollfd p{fd, POLLIN, 0};
      while (!stop) {
        if (poll(&p, 1, 50) > 0) {
          const ssize_t n = ::recv(fd, sink, sizeof sink, 0);
          if (n <= 0) break;
          bytes += uint64_t(n);
        }
      }
    });
  };
  std::thread reader = drain(c.native_handle(), received), reader2 = drain(c2.native_handle(), received2);
  std::this_thread::sleep_for(1000ms);  // warm-up: subscriptions, first handler allocations
  const uint64_t before = g_allocations.load();
  const uint64_t bytes_before = received.load(), bytes2_before = received2.load();
  std::this_thread::sleep_for(1000ms);  // ~60 ticks, each encoding 10 streams and writing to the clients
  const uint64_t during = g_allocations.load() - before;
  EXPECT_GT(received.load() - bytes_before, 50u * 8 * 150) << "the client should have been streamed to";
  EXPECT_GT(received2.load() - bytes2_before, 50u * 8 * 100) << "the writer thread's client should have been streamed to";
  EXPECT_EQ(during, 0u) << "allocations during steady-state streaming";
  stop = true;
  reader.join();
  reader2.join();
  app.request_stop();
  io.join();
}

// Level of detail (issue 13 item 6): the budget's decision itself, and a
// server whose every auto avatar the budget holds at every 4th tick (a
// budget no tick can meet), allocate nothing. That server runs two tick
// threads (issue 14 item 1): the release, the join, the gather copied out
// of the workers and the rebalances allocate nothing either (the test
// above covers the one-thread tick).
TEST(ServerAllocation, TheTickBudgetAllocatesNothing) {
  std::vector<int32_t> priorities(1000);
  std::vector<uint32_t> subscribers(1000);
  std::vector<uint8_t> auto_lod(1000, 1), rates(1000, 1);
  std::vector<uint32_t> order(1000);
  for (std::size_t i = 0; i < priorities.size(); ++i) priorities[i] = int32_t(i % 7), subscribers[i] = uint32_t(i % 3);
  const server::LodBudgetJob degrade{.cost_us = 1000, .budget_us = 100, .priorities = priorities, .subscribers = subscribers,
                                     .auto_lod = auto_lod, .rates = rates, .order = order};
  uint64_t before = g_allocations.load();
  EXPECT_GT(degrade.Run(), 0u);
  server::LodBudgetJob recover = degrade;
  recover.cost_us = 1;
  EXPECT_GT(recover.Run(), 0u);
  EXPECT_EQ(g_allocations.load() - before, 0u) << "allocations in LodBudgetJob::Run";

  auto loaded = server::load_scene(server::demo_scene(8));
  ASSERT_TRUE(loaded);
  server::ServerOptions opt;
  opt.port = 0;
  opt.hz = 60;
  opt.handle_signals = false;
  opt.log_connections = false;
  opt.tick_budget_percent = 1e-6;
  opt.tick_threads = 2;
  server::ServerApp app(*loaded, opt);
  const uint16_t port = *app.listen();
  std::thread io([&] { app.run(); });
  client::Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", port, 2000ms));
  ASSERT_TRUE(c.handshake("alloc-test", 2000ms));
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  ASSERT_TRUE(c.send_request(sub));
  static char sink[1 << 16];
  std::atomic<bool> stop{false};
  std::thread reader([&] {
    pollfd p{c.native_handle(), POLLIN, 0};
    while (!stop)
      if (poll(&p, 1, 50) > 0 && ::recv(c.native_handle(), sink, sizeof sink, 0) <= 0) break;
  });
  std::this_thread::sleep_for(1000ms);  // warm-up: three decisions take every avatar to rate 4
  before = g_allocations.load();
  std::this_thread::sleep_for(1000ms);
  EXPECT_EQ(g_allocations.load() - before, 0u) << "allocations while the budget holds avatars at rate 4";
  stop = true;
  reader.join();
  app.request_stop();
  io.join();
}
