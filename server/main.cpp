// posecast-server: plays the scene's avatars at a fixed tick and streams
// their poses to every subscribed client.
#include <charconv>
#include <chrono>
#include <optional>
#include <cmath>
#include <csignal>
#include <cstdio>
#include <iostream>

#include <CLI/CLI.hpp>
#include <fmt/format.h>

#include "anim/simd_path.h"
#include "netsim/impairment.h"
#include "posecast/version.h"
#include "server/log.h"
#include "server/scene.h"
#include "server/nats_subjects.h"
#include "server/server_app.h"
#include "server/shared_data.h"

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

}  // namespace

int main(int argc, char** argv) {
  using namespace posecast::server;
  std::signal(SIGINT, note_stop);
  std::signal(SIGTERM, note_stop);
  // Writing stats to a stdout nobody reads any more must fail quietly, not kill the server.
  std::signal(SIGPIPE, SIG_IGN);
  CLI::App app{"posecast-server: streams skeletal animation poses to remote avatars.\n"
               "With no --config it serves the built-in demo avatar (the model `posecast-client make-avatar` writes)."};
  app.set_version_flag("--version", posecast::version_line("posecast-server"));
  ServerOptions opt;
  std::string config;
  int demo = 4;
  double stats = 0;
  std::string log_format = "text";
  app.add_option("--config", config, "Scene file (JSON), see README")->check(CLI::ExistingFile);
  app.add_option("--demo", demo, "Demo avatar instances when no --config")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--assets", opt.assets, "Folder that add_avatar and reload read files from (none: builtin avatars only)")
      ->check(CLI::ExistingDirectory);
  app.add_option("--hz", opt.hz, "Tick rate")->check(CLI::Range(kMinHz, kMaxHz))->capture_default_str();
  opt.tick_budget_percent = kDefaultTickBudgetPercent;
  app.add_option("--tick-budget", opt.tick_budget_percent,
                 "Level of detail: when the smoothed tick work nears this percentage of the period, avatars with lod "
                 "\"auto\" update every 2nd or 4th tick, least important first (0 = off)")
      ->check(CLI::Range(0.0, 100.0))->capture_default_str();
  // Checks a thread count option with `check` (check_tick_threads, check_io_threads).
  const auto thread_count = [](auto check) {
    return [check](const std::string& v) -> std::string {
      int n = 0;
      const auto [end, err] = std::from_chars(v.data(), v.data() + v.size(), n);
      if (err != std::errc() || end != v.data() + v.size()) return v + " is not a whole number";
      auto checked = check(n);
      return checked ? "" : checked.error();
    };
  };
  app.add_option("--io-threads", opt.io_threads,
                 fmt::format("Threads that write the fan-out's frames to the clients' sockets, the I/O thread included "
                             "(1..{}); control, reads and the fan-out's bookkeeping stay on the I/O thread",
                             kMaxIoThreads))
      ->check(thread_count(check_io_threads))
      ->capture_default_str();
  app.add_option("--tick-threads", opt.tick_threads,
                 fmt::format("Threads that run the tick's avatars, the tick thread included (1..{}; default: the CPUs "
                             "this process may use, less the --io-threads, at least 1)", kMaxTickThreads))
      ->check(thread_count(check_tick_threads));
  app.add_flag("!--no-pin-tick-threads", opt.pin_tick_threads,
               "Let the scheduler place the tick threads (by default, with more than one and no more than the CPUs "
               "this process may use, tick thread k runs only on the k-th of those CPUs)");
  app.add_option("--port", opt.port, "TCP port (0 = ephemeral)")->capture_default_str();
  app.add_option("--bind", opt.bind, "Address to listen on")->capture_default_str();
  app.add_option("--max-clients", opt.max_clients, "Clients beyond this are refused")->check(CLI::Range(1, 100000))->capture_default_str();
  app.add_option("--stats", stats, "Log a stats line (the stats reply's fields) every N seconds (0 = never)")->check(CLI::Range(0.0, 3600.0));
  app.add_option("--max-per-address", opt.max_per_address, "Connections from one source address beyond this are refused (0 = no cap)")
      ->capture_default_str();
  app.add_option("--client-budget", opt.session.limits.client_budget_bytes,
                 "Bytes one client may make the server hold (replies, SKELETONs, two frames per subscription, buffers); "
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
  std::optional<uint16_t> udp_port;
  app.add_option("--udp-port", udp_port,
                 "UDP port for pose datagrams, keyframes and deltas (PROTOCOL.md §12; 0 = ephemeral; default none)");
  std::string impair;
  app.add_option("--impair", impair,
                 "For tests: impair every UDP client's send path, e.g. loss=5%,delay=80ms,jitter=20ms,outage=3s+1s,seed=1 "
                 "(the client's --impair; outage times from the start)")
      ->check([](const std::string& v) -> std::string { auto s = posecast::netsim::parse_impairment(v); return s ? "" : s.error(); });
  app.add_option("--allow-origin", opt.http.allowed_origins,
                 "Origin allowed to open /stream from a browser (repeatable; * = any). Default: the page's own host");
  std::string web_root = (shared_data_dir() / "web").string();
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
                 "one sender per port: while it is live, other senders' datagrams are rejected)")
      ->check([](const std::string& v) -> std::string { auto t = parse_vmc_input(v); return t ? "" : t.error(); });
  std::vector<std::string> vmc_in_allow;
  app.add_option("--vmc-in-allow", vmc_in_allow,
                 "Also accept VMC input from HOST (name or address) besides each port's one sender (repeatable; "
                 "every --vmc-in port)");
  std::string publish_scene, relay, publish_encodings = "TRS_Q";
  std::string demo_prefix = "demo-";
  app.add_option("--demo-prefix", demo_prefix, "Name prefix of the demo instances (PREFIX0, PREFIX1, ...): distinct per publisher of one scene")
      ->capture_default_str();
  app.add_option("--nats", opt.nats_url, "NATS server(s): nats://HOST:PORT[,nats://...] (with --publish or --relay)");
  app.add_option("--nats-name", opt.nats_name, "This server's name on NATS, in errors and describe replies (default posecast-SERVER_ID)");
  app.add_option("--publish", publish_scene, "Publish every avatar's frames on NATS as scene SCENE (PROTOCOL.md §13)");
  app.add_option("--publish-encodings", publish_encodings,
                 "Comma-separated: TRS_Q, TRS_F32, MAT43_F32_local, MAT43_F32_model, MAT43_F32_palette")
      ->capture_default_str();
  app.add_option("--relay", relay, "Edge server: serve SCENE[.AVATAR] from NATS, simulating nothing (no --config)");
  app.add_flag("--quiet", [&](int64_t) { opt.log_connections = false; }, "Do not log connects and disconnects");
  app.add_option("--log-format", log_format, "stderr log lines: text (timestamp level event key=value...) or json (one object per line)")
      ->check(CLI::IsMember({"text", "json"}))
      ->each([](const std::string& f) { set_log_format(*parse_log_format(f)); })
      ->capture_default_str();
  // Issue 14: force either kernel set (tests, comparisons); default POSECAST_SIMD, else the best this CPU runs.
  app.add_option("--simd", "SIMD kernels (animation, TRS_Q codec): sse2, avx2 or auto")
      ->check(CLI::IsMember({"sse2", "avx2", "auto"}))
      ->each([](const std::string& p) {
        if (!posecast::anim::set_simd_path(*posecast::anim::parse_simd_path(p)))
          throw CLI::ValidationError("--simd", p + " is not supported by this CPU");
      });
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    log_event(LogLevel::kError, "bad_usage", {{"error", e.what()}, {"help", "posecast-server --help"}});
    return 2;
  }
  if (app.count("--tick-threads") == 0) opt.tick_threads = default_tick_threads(opt.io_threads);
  // Each tick waits for its last worker and each fan-out for its last
  // writer: threads that share a core make both wait for each other.
  if (const int cpus = usable_cpus(); opt.tick_threads + opt.io_threads > cpus)
    log_event(LogLevel::kWarn, "threads_over_cpus",
              {{"tick_threads", opt.tick_threads}, {"io_threads", opt.io_threads}, {"cpus", cpus},
               {"why", "a tick waits for its last worker and a fan-out for its last writer: threads sharing a core delay both"}});
  opt.stats_interval_s = stats;
  if ((!publish_scene.empty() || !relay.empty()) && opt.nats_url.empty()) {
    log_event(LogLevel::kError, "bad_usage", {{"error", "--publish and --relay need --nats URL"}});
    return 2;
  }
  if (!publish_scene.empty() && !relay.empty()) {
    log_event(LogLevel::kError, "bad_usage", {{"error", "--publish and --relay exclude each other"}});
    return 2;
  }
  if (!relay.empty() && (!config.empty() || !vmc_out.empty() || !vmc_in.empty())) {
    log_event(LogLevel::kError, "bad_usage", {{"error", "--relay simulates nothing: no --config, --vmc-out or --vmc-in"}});
    return 2;
  }
  if (!publish_scene.empty()) {
    opt.publish_scene = publish_scene;
    opt.publish_kinds.clear();
    for (std::string_view rest = publish_encodings; !rest.empty();) {
      const std::string_view token = rest.substr(0, rest.find(','));
      rest.remove_prefix(std::min(rest.size(), token.size() + 1));
      const auto kind = parse_subject_token(token);
      if (!kind) {
        log_event(LogLevel::kError, "bad_usage", {{"error", fmt::format("--publish-encodings: unknown \"{}\"", token)}});
        return 2;
      }
      opt.publish_kinds.push_back(*kind);
    }
  }
  if (!relay.empty()) {
    const std::size_t dot = relay.find('.');
    opt.relay = NatsRelayOptions{.scene = relay.substr(0, dot), .avatars = dot == std::string::npos ? "*" : relay.substr(dot + 1)};
  }
  if (http_port != "off") opt.http_port = *parse_port(http_port);
  opt.udp_port = udp_port;
  opt.udp_impairment = *posecast::netsim::parse_impairment(impair);
  opt.web_root = web_root;
  for (const std::string& v : vmc_out) opt.vmc_out.push_back(*parse_vmc_target(v));
  for (const std::string& v : vmc_in) opt.vmc_in.push_back(*parse_vmc_input(v));
  opt.session.idle_timeout = std::chrono::milliseconds(std::llround(idle_s * 1000));

  std::vector<AvatarSpec> specs;
  if (!config.empty()) {
    auto parsed = read_scene_file(config);
    if (!parsed) {
      log_event(LogLevel::kError, "bad_scene", {{"error", parsed.error().message}});
      return 2;
    }
    for (const std::string& w : parsed->warnings) log_event(LogLevel::kWarn, "scene_warning", {{"warning", w}});
    specs = std::move(parsed->avatars);
    opt.vmc_out.insert(opt.vmc_out.end(), parsed->vmc_out.begin(), parsed->vmc_out.end());
    for (const AvatarSpec& s : specs)
      if (s.vmc_in_port) opt.vmc_in.push_back({*s.vmc_in_port, s.name, s.vmc_in_allow});
  } else if (!opt.relay) {
    specs = demo_scene(demo);
    for (std::size_t i = 0; i < specs.size(); ++i) specs[i].name = demo_prefix + std::to_string(i);
  }
  for (VmcInputSpec& in : opt.vmc_in) in.allow.insert(in.allow.end(), vmc_in_allow.begin(), vmc_in_allow.end());
  auto loaded = load_scene(specs);
  if (!loaded) {
    log_event(LogLevel::kError, "bad_scene", {{"error", loaded.error().message}});
    return 2;
  }
  ServerApp server(*loaded, opt);
  // The avatars, the GLB downloads and the scene editor hold what they use
  // of it: without this, every start-up file's asset and GLB would outlive
  // the avatars a remove_avatar or reload retires.
  loaded->clear();
  loaded->shrink_to_fit();
  // The server's signal_set took SIGINT/SIGTERM over in its constructor and
  // queues any that come from now on, so none falls between the two.
  if (stop_before_serving) {
    log_event(LogLevel::kInfo, "stopped_before_serving");
    return 0;
  }
  if (auto vmc = server.open_vmc(); !vmc) {
    log_event(LogLevel::kError, "vmc_failed", {{"error", vmc.error()}});
    return 2;
  }
  if (auto nats = server.open_nats(); !nats) {
    log_event(LogLevel::kError, "nats_failed", {{"error", nats.error()}});
    return 2;
  }
  auto port = server.listen();
  if (!port) {
    log_event(LogLevel::kError, "listen_failed", {{"bind", opt.bind}, {"port", opt.port}, {"error", port.error()}});
    return 2;
  }
  // CONVENTIONS.md 11: the first stdout line, always, with the real port;
  // the HTTP port, when there is one, on the second; then the UDP port.
  fmt::print("listening on {}:{}\n", opt.bind, *port);
  if (opt.http_port) fmt::print("http on {}:{}\n", opt.bind, server.http_port());
  if (opt.udp_port) fmt::print("udp on {}:{}\n", opt.bind, server.udp_port());
  std::fflush(stdout);
  for (const std::string& w : server.warnings()) log_event(LogLevel::kWarn, "web_root_warning", {{"warning", w}});
  log_event(LogLevel::kInfo, "serving",
            {{"avatars", server.avatar_count()}, {"hz", opt.hz}, {"tick_threads", opt.tick_threads}, {"io_threads", opt.io_threads}, {"bind", opt.bind}, {"port", *port},
             {"http_port", opt.http_port ? nlohmann::json(server.http_port()) : nlohmann::json(nullptr)},
             {"udp_port", opt.udp_port ? nlohmann::json(server.udp_port()) : nlohmann::json(nullptr)},
             {"web_root", opt.web_root}, {"shared_dir", shared_data_dir().string()},
             {"version", posecast::kVersion}, {"git_commit", posecast::kGitCommit}});
  for (const VmcTarget& t : opt.vmc_out)
    log_event(LogLevel::kInfo, "vmc_out", {{"avatar", t.avatar.empty() ? nlohmann::json(nullptr) : nlohmann::json(t.avatar)},
                                           {"host", t.host}, {"port", t.port}});
  for (std::size_t i = 0; i < opt.vmc_in.size(); ++i)
    log_event(LogLevel::kInfo, "vmc_in", {{"bind", opt.bind}, {"port", server.vmc_input_port(i)}, {"avatar", opt.vmc_in[i].avatar}});
  server.run();
  log_event(LogLevel::kInfo, "stopped");
  return 0;
}
