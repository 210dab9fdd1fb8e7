#pragma once
// ServerApp: the composition root. It owns the avatars and the components
// (TickLoop, SessionRegistry, ControlHandler, Listener) and wires them on one
// I/O io_context; each component keeps its own role. Tests run it in-process.
#include <chrono>
#include <filesystem>
#include <optional>
#include <memory>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/posix/stream_descriptor.hpp>
#include <boost/asio/signal_set.hpp>
#include <boost/asio/steady_timer.hpp>
#include <tl/expected.hpp>

#include "server/avatar_sim.h"
#include "server/command_queue.h"
#include "server/control_handler.h"
#include "server/http_server.h"
#include "server/listener.h"
#include "server/nats_link.h"
#include "server/nats_publisher.h"
#include "server/nats_relay.h"
#include "server/scene.h"
#include "server/scene_editor.h"
#include "server/server_stats.h"
#include "server/session_registry.h"
#include "server/tick_loop.h"
#include "server/tick_notifier.h"
#include "server/udp_channel.h"
#include "server/vmc_input.h"
#include "server/vmc_output.h"

namespace posecast::server {

inline constexpr int kMinHz = 24, kMaxHz = 240;

struct ServerOptions {
  std::string bind = "127.0.0.1";
  uint16_t port = 7400;
  int hz = 30;
  std::size_t max_clients = 1024;
  std::size_t max_per_address = 256;  // connections from one source address; 0 = no cap
  std::size_t memory_budget_bytes = kDefaultMemoryBudgetBytes;
  double stats_interval_s = 0;  // 0: no periodic stats line
  // --tick-budget: the level-of-detail budget, percent of the period; 0: off.
  // Off unless asked for (the binary asks for kDefaultTickBudgetPercent), so
  // that an embedding, or a test, never sees its rates depend on how fast
  // the machine is.
  double tick_budget_percent = 0;
  // --tick-threads: the tick thread plus workers over the avatars (1 ..
  // kMaxTickThreads). 1 unless asked for (the binary asks for
  // default_tick_threads()): an embedding, or a test, gets no threads it
  // did not ask for.
  int tick_threads = 1;
  // With more than one tick thread and no more than the usable CPUs, each
  // runs only on its own CPU (TickWorkers; --no-pin-tick-threads turns it off).
  bool pin_tick_threads = true;
  // --io-threads: the I/O thread plus writers for the fan-out's socket
  // writes (1 .. kMaxIoThreads; SessionRegistry::fan_out). 1 unless asked for.
  int io_threads = 1;
  bool handle_signals = true;
  bool log_connections = true;
  SessionConfig session;
  // HTTP/WebSocket endpoint (the binary's default is kDefaultHttpPort);
  // nullopt: none. Same bind address as TCP.
  std::optional<uint16_t> http_port;
  std::filesystem::path web_root;  // the browser viewer's files; empty: none served
  std::optional<uint16_t> udp_port;  // UDP pose datagrams (--udp-port); nullopt: none
  netsim::ImpairmentSpec udp_impairment;  // --impair (tests): every UDP client's send path; inactive: none
  HttpConfig http;
  std::vector<VmcTarget> vmc_out;  // --vmc-out
  uint32_t vmc_rate_divisor = 1;
  std::vector<VmcInputSpec> vmc_in;  // --vmc-in
  // NATS (PROTOCOL.md §13): with a url, publish the avatars (publish_scene)
  // or relay a scene (relay: then the server is built with no avatars).
  std::string nats_url;
  std::string nats_name;  // this server in errors and describe replies
  std::optional<std::string> publish_scene;
  std::vector<StreamKind> publish_kinds{StreamKind::kTrsQ};
  std::optional<NatsRelayOptions> relay;
  // --assets: the folder add_avatar and reload read files from; empty: builtin avatars only.
  std::filesystem::path assets;
};

inline constexpr uint16_t kDefaultHttpPort = 7480;

class ServerApp {
 public:
  ServerApp(const std::vector<LoadedAvatar>& avatars, ServerOptions options);
  ~ServerApp();

  // Opens the TCP port, then the HTTP and UDP ports when there are; returns
  // the bound TCP port (the real one for port 0). Refuses, first, a
  // tick_threads or io_threads out of range (check_tick_threads, check_io_threads).
  tl::expected<uint16_t, std::string> listen();
  uint16_t http_port() const { return http_port_; }
  uint16_t udp_port() const { return udp_.port(); }  // bound by listen(); 0 when off
  // Before run(): the VMC outputs (bone maps, addresses, socket); an error
  // names the output or the avatar. Nothing to do without --vmc-out.
  tl::expected<void, std::string> open_vmc();
  uint16_t vmc_input_port(std::size_t i) const { return vmc_in_.port(i); }
  VmcInputStats vmc_input_stats(std::size_t i) const { return vmc_in_.stats(i); }  // after run()
  // Before run(): connects to NATS and opens the publisher or the relay.
  // Nothing to do without nats_url.
  tl::expected<void, std::string> open_nats();
  const VmcOutputStats& vmc_stats() const { return vmc_.stats(); }  // I/O thread, or after run()  // bound by listen(); 0 when off
  // Warnings from setting up the viewer's files, for the log.
  const std::vector<std::string>& warnings() const { return warnings_; }
  // Runs the I/O loop on the calling thread until stopped.
  void run();
  // Any thread: graceful stop (stop accepting, flush within a deadline, exit).
  void request_stop();
  std::size_t avatar_count() const { return control_.live_avatar_count(); }  // I/O thread, or before run()
  // Ticks, late and skipped ticks, …: atomics, readable from any thread (benchmarks).
  const ServerStats& stats() const { return stats_; }

 private:
  void wait_for_ticks();
  void print_stats();

  ServerOptions options_;
  boost::asio::io_context io_;
  std::vector<std::unique_ptr<AvatarSim>> avatars_;
  // What the tick plays. A relay's tick runs over none: its avatars belong to the I/O thread.
  TickAvatars tick_avatars_;
  uint64_t server_id_;
  ServerStats stats_;
  CommandQueue commands_;
  TickNotifier notifier_;
  TickLoop tick_;
  SessionRegistry registry_;
  SceneEditor scene_editor_;
  ControlHandler control_;
  Listener listener_;
  HttpContent http_content_;
  HttpServer http_;
  Listener http_listener_;
  VmcOutput vmc_;
  VmcInput vmc_in_;
  UdpChannel udp_;
  NatsLink nats_;
  NatsPublisher nats_publisher_;
  NatsRelay nats_relay_;
  std::vector<std::string> warnings_;
  uint16_t http_port_ = 0;
  boost::asio::posix::stream_descriptor tick_events_;
  boost::asio::signal_set signals_;
  boost::asio::steady_timer stats_timer_, stop_deadline_;
  bool stopping_ = false;
};

}  // namespace posecast::server
