// posecast-server: plays the scene's avatars at a fixed tick and streams
// their poses to every subscribed client.
#include <charconv>
#include <chrono>
#include <filesystem>
#include <optional>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <iostream>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "server/scene.h"
#include "server/server_app.h"

namespace {

// Set by SIGINT/SIGTERM until ServerApp's signal_set owns them: loading a big
// scene takes seconds, and a stop then must exit 0, not kill the process.
volatile std::sig_atomic_t stop_before_serving = 0;

extern "C" void note_stop(int) { stop_before_serving = 1; }

std::optional<uint16_t> parse_port(const std::string& v) {
  unsigned port = 0;
  const auto [end, err] = std::from_chars(v.data(), v.data() + v.size(), port);
  if (err != std::errc() || end != v.data() + v.size() || port > 65535) return std::nullopt;
  return uint16_t(port);
}

// The viewer's files: beside an installed binary (PREFIX/bin/../share/posecast/web),
// else the source tree this binary was built from.
std::filesystem::path default_web_root() {
  std::error_code ec;
  const auto exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (!ec) {
    const auto installed = exe.parent_path().parent_path() / "share" / "posecast" / "web";
    if (std::filesystem::is_directory(installed, ec)) return installed;
  }
  return std::filesystem::path(POSECAST_SOURCE_DIR) / "web";
}

}  // namespace

int main(int argc, char** argv) {
  using namespace posecast::server;
  std::signal(SIGINT, note_stop);
  std::signal(SIGTERM, note_stop);
  // Writing stats to a stdout nobody reads any more must fail quietly, not kill the server.
  std::signal(SIGPIPE, SIG_IGN);
  CLI::App app{"posecast-server: streams skeletal animation poses to remote avatars.\n"
               "With no --config it serves the built-in demo avatar (the model `posecast-client make-avatar` writes)."};
  ServerOptions opt;
  std::string config;
  int demo = 4;
  double stats = 0;
  app.add_option("--config", config, "Scene file (JSON), see README")->check(CLI::ExistingFile);
  app.add_option("--demo", demo, "Demo avatar instances when no --config")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--hz", opt.hz, "Tick rate")->check(CLI::Range(kMinHz, kMaxHz))->capture_default_str();
  app.add_option("--port", opt.port, "TCP port (0 = ephemeral)")->capture_default_str();
  app.add_option("--bind", opt.bind, "Address to listen on")->capture_default_str();
  app.add_option("--max-clients", opt.max_clients, "Clients beyond this are refused")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--stats", stats, "Print a stats line every N seconds (0 = never)")->check(CLI::Range(0.0, 3600.0));
  app.add_option("--max-per-address", opt.max_per_address, "Connections from one source address beyond this are refused (0 = no cap)")
      ->capture_default_str();
  app.add_option("--client-budget", opt.session.limits.client_budget_bytes,
                 "Bytes one client may make the server hold (replies, SKELETONs, frame slots, buffers); "
                 "a client over it is disconnected. Units: 512KiB, 4MiB, ...")
      ->transform(CLI::AsSizeValue(false))
      ->check(CLI::Range(kMinClientBudgetBytes, std::size_t(1) << 40))
      ->capture_default_str();
  app.add_option("--memory-budget", opt.memory_budget_bytes,
                 "Bytes all clients together may make the server hold; past it new subscriptions are refused")
      ->transform(CLI::AsSizeValue(false))
      ->check(CLI::Range(kMinClientBudgetBytes, std::size_t(1) << 44))
      ->capture_default_str();
  double idle_s = double(opt.session.idle_timeout.count()) / 1000;
  app.add_option("--idle-timeout", idle_s, "Seconds a client with no subscription may stay silent before it is closed (0 = never)")
      ->check(CLI::Range(0.0, 86400.0))
      ->capture_default_str();
  std::string http_port = std::to_string(kDefaultHttpPort);
  app.add_option("--http-port", http_port,
                 "HTTP and WebSocket port: the browser viewer at /, /stream, /avatars, /metrics (0 = ephemeral, off = none)")
      ->check([](const std::string& v) -> std::string {
        return v == "off" || parse_port(v) ? "" : "a port number 0..65535 or off";
      })
      ->capture_default_str();
  app.add_option("--allow-origin", opt.http.allowed_origins,
                 "Origin allowed to open /stream from a browser (repeatable; * = any). Default: the page's own host");
  std::string web_root = default_web_root().string();
  app.add_option("--web-root", web_root, "Folder of the browser viewer's files")->capture_default_str();
  std::vector<std::string> vmc_out;
  app.add_option("--vmc-out", vmc_out,
                 "Send poses to a VMC receiver as OSC over UDP: HOST[:PORT][@AVATAR] (repeatable; port 39539; "
                 "without @AVATAR every avatar)")
      ->check([](const std::string& v) -> std::string { auto t = parse_vmc_target(v); return t ? "" : t.error(); });
  app.add_option("--vmc-rate-divisor", opt.vmc_rate_divisor, "Send VMC every D-th tick")
      ->check(CLI::Range(1u, kMaxVmcRateDivisor))
      ->capture_default_str();
  std::vector<std::string> vmc_in;
  app.add_option("--vmc-in", vmc_in,
                 "Play an avatar from a VMC sender: PORT=AVATAR (repeatable; listens on --bind; "
                 "one sender per port)")
      ->check([](const std::string& v) -> std::string { auto t = parse_vmc_input(v); return t ? "" : t.error(); });
  app.add_flag("--quiet", [&](int64_t) { opt.log_connections = false; }, "Do not log connects and disconnects");
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return 2;
  }
  opt.stats_interval_s = stats;
  if (http_port != "off") opt.http_port = *parse_port(http_port);
  opt.web_root = web_root;
  for (const std::string& v : vmc_out) opt.vmc_out.push_back(*parse_vmc_target(v));
  for (const std::string& v : vmc_in) opt.vmc_in.push_back(*parse_vmc_input(v));
  opt.session.idle_timeout = std::chrono::milliseconds(std::llround(idle_s * 1000));

  std::vector<AvatarSpec> specs;
  if (!config.empty()) {
    auto parsed = read_scene_file(config);
    if (!parsed) {
      fmt::print(stderr, "posecast-server: {}\n", parsed.error().message);
      return 2;
    }
    for (const std::string& w : parsed->warnings) fmt::print(stderr, "posecast-server: warning: {}\n", w);
    specs = std::move(parsed->avatars);
    opt.vmc_out.insert(opt.vmc_out.end(), parsed->vmc_out.begin(), parsed->vmc_out.end());
    for (const AvatarSpec& s : specs)
      if (s.vmc_in_port) opt.vmc_in.push_back({*s.vmc_in_port, s.name});
  } else {
    specs = demo_scene(demo);
  }
  auto loaded = load_scene(specs);
  if (!loaded) {
    fmt::print(stderr, "posecast-server: {}\n", loaded.error().message);
    return 2;
  }
  ServerApp server(*loaded, opt);
  // The server's signal_set took SIGINT/SIGTERM over in its constructor and
  // queues any that come from now on, so none falls between the two.
  if (stop_before_serving) {
    fmt::print(stderr, "posecast-server: stopped before serving\n");
    return 0;
  }
  if (auto vmc = server.open_vmc(); !vmc) {
    fmt::print(stderr, "posecast-server: {}\n", vmc.error());
    return 2;
  }
  auto port = server.listen();
  if (!port) {
    fmt::print(stderr, "posecast-server: {}:{}: {}\n", opt.bind, opt.port, port.error());
    return 2;
  }
  // CONVENTIONS.md 11: the first stdout line, always, with the real port;
  // the HTTP port, when there is one, on the second.
  fmt::print("listening on {}:{}\n", opt.bind, *port);
  if (opt.http_port) fmt::print("http on {}:{}\n", opt.bind, server.http_port());
  std::fflush(stdout);
  for (const std::string& w : server.warnings()) fmt::print(stderr, "posecast-server: warning: {}\n", w);
  fmt::print(stderr, "serving {} avatars at {} Hz\n", server.avatar_count(), opt.hz);
  for (const VmcTarget& t : opt.vmc_out)
    fmt::print(stderr, "vmc out: {} to {}:{}\n", t.avatar.empty() ? "every avatar" : "\"" + t.avatar + "\"", t.host, t.port);
  for (std::size_t i = 0; i < opt.vmc_in.size(); ++i)
    fmt::print(stderr, "vmc in: {}:{} plays \"{}\"\n", opt.bind, server.vmc_input_port(i), opt.vmc_in[i].avatar);
  server.run();
  fmt::print(stderr, "posecast-server: stopped\n");
  return 0;
}
