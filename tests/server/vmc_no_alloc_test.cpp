// A VMC output allocates nothing per frame, liblo included: malloc itself
// (and so operator new, and liblo's own allocations) is counted while a
// server sends 8 avatars to a loopback UDP receiver.
#include <poll.h>
#include <sys/socket.h>

#include <atomic>
#include <chrono>
#include <cstdlib>
#include <thread>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <gtest/gtest.h>

#include "server/server_app.h"

namespace {
std::atomic<uint64_t> g_mallocs{0};
}

// glibc's own entry points underneath: every malloc in the process, in any
// library, passes through these.
extern "C" {
void* __libc_malloc(std::size_t);
void* __libc_calloc(std::size_t, std::size_t);
void* __libc_realloc(void*, std::size_t);
void* malloc(std::size_t n) {
  g_mallocs.fetch_add(1, std::memory_order_relaxed);
  return __libc_malloc(n);
}
void* calloc(std::size_t n, std::size_t s) {
  g_mallocs.fetch_add(1, std::memory_order_relaxed);
  return __libc_calloc(n, s);
}
void* realloc(void* p, std::size_t n) {
  g_mallocs.fetch_add(1, std::memory_order_relaxed);
  return __libc_realloc(p, n);
}
}

using namespace posecast;
using namespace std::chrono_literals;

TEST(VmcAllocation, OutputAllocatesNothingPerFrame) {
  boost::asio::io_context io;
  boost::asio::ip::udp::socket rx(io, {boost::asio::ip::make_address("127.0.0.1"), 0});
  auto loaded = server::load_scene(server::demo_scene(8));
  ASSERT_TRUE(loaded);
  server::ServerOptions opt;
  opt.port = 0;
  opt.hz = 60;
  opt.handle_signals = false;
  opt.log_connections = false;
  opt.vmc_out = {{"127.0.0.1", rx.local_endpoint().port(), ""}};
  server::ServerApp app(*loaded, opt);
  ASSERT_TRUE(app.open_vmc());
  ASSERT_TRUE(app.listen());
  std::thread server_thread([&] { app.run(); });
  static char sink[1 << 16];
  std::atomic<bool> stop{false};
  std::atomic<uint64_t> datagrams{0};
  std::thread reader([&] {
    pollfd p{rx.native_handle(), POLLIN, 0};
    while (!stop)
      if (poll(&p, 1, 50) > 0 && ::recv(rx.native_handle(), sink, sizeof sink, 0) > 0) ++datagrams;
  });
  std::this_thread::sleep_for(1000ms);  // warm-up
  const uint64_t before = g_mallocs.load(), datagrams_before = datagrams.load();
  ASSERT_GT(before, 0u) << "malloc is not being counted: the test would prove nothing";
  std::this_thread::sleep_for(1000ms);  // ~60 ticks x 8 avatars x 2 datagrams
  const uint64_t during = g_mallocs.load() - before;
  EXPECT_GT(datagrams.load() - datagrams_before, 60u * 8) << "the receiver should have been sent to";
  EXPECT_EQ(during, 0u) << "mallocs during steady-state VMC output";
  stop = true;
  reader.join();
  app.request_stop();
  server_thread.join();
}
