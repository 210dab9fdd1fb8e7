#pragma once
// An in-process posecast server on 127.0.0.1 port 0 (and, with `http`, an
// HTTP/WebSocket port 0; with `udp`, a UDP port 0), run on its own thread; stopped by the destructor.
// Tests that need other options (VMC outputs and inputs, …) set them through
// `configure`; the server then opens its VMC side, listens and runs as
// posecast-server does.
#include <chrono>
#include <functional>
#include <memory>
#include <thread>

#include <gtest/gtest.h>

#include "server/server_app.h"

namespace posecast::test {

struct TestServer {
  using Configure = std::function<void(server::ServerOptions&)>;
  using EditScene = std::function<void(std::vector<server::AvatarSpec>&)>;

  std::unique_ptr<server::ServerApp> app;
  std::thread thread;
  uint16_t port = 0, http_port = 0, udp_port = 0;

  // udp: a UDP port 0 for pose datagrams (PROTOCOL.md §12).
  explicit TestServer(int avatars = 2, int hz = 60, server::SessionConfig session = {}, std::size_t max_clients = 1024,
                      bool http = false, bool udp = false)
      : TestServer(avatars, hz, [&](server::ServerOptions& opt) {
          opt.session = session;
          opt.max_clients = max_clients;
          if (http) opt.http_port = 0;
          if (udp) opt.udp_port = 0;
        }) {}

  // `edit_scene` changes the demo avatars' specs before they load.
  TestServer(int avatars, int hz, const Configure& configure, const EditScene& edit_scene = {}) {
    std::vector<server::AvatarSpec> specs = server::demo_scene(avatars);
    if (edit_scene) edit_scene(specs);
    auto loaded = server::load_scene(specs);
    EXPECT_TRUE(loaded);
    server::ServerOptions opt;
    opt.port = 0;
    opt.hz = hz;
    opt.handle_signals = false;
    opt.log_connections = false;
    configure(opt);
    app = std::make_unique<server::ServerApp>(*loaded, opt);
    auto vmc = app->open_vmc();
    EXPECT_TRUE(vmc) << vmc.error();
    port = app->listen().value_or(0);
    http_port = app->http_port();
    udp_port = app->udp_port();
    EXPECT_NE(port, 0);
    thread = std::thread([this] { app->run(); });
  }
  // Returns how long the graceful stop took.
  std::chrono::milliseconds stop() {
    const auto t0 = std::chrono::steady_clock::now();
    if (thread.joinable()) {
      app->request_stop();
      thread.join();
    }
    return std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() - t0);
  }
  ~TestServer() { stop(); }
};

}  // namespace posecast::test
