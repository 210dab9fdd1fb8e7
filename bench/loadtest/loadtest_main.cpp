// posecast-loadtest: how many avatars and clients one machine holds.
//
// One run: starts posecast-server (N avatars, ephemeral port) or uses an
// existing one (--host/--port), starts the client fleet as a separate process
// (this binary in --fleet mode), warms up, resets the server's tick
// statistics, measures for --seconds and reports tick p50/p99/max, late and
// skipped ticks, frames received vs expected, arrival jitter, dropped
// frames, bytes/s, server CPU per tick and memory.
// --sweep doubles N (then bisects) until the tick p99 exceeds the budget;
// --sweep-clients does the same for M (with --bare, then for the bare bound,
// and compares what each holds); --sweep-tick-threads measures N
// avatars with 1, 2, ... --tick-threads tick threads, one server each, back
// to back, and prints the scaling.
#include <array>
#include <cmath>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <iostream>
#include <optional>
#include <thread>

#include <CLI/CLI.hpp>
#include <fmt/format.h>
#include <fmt/ranges.h>
#include <nlohmann/json.hpp>

#include <signal.h>

#include "bench/loadtest/bare_server.h"
#include "bench/loadtest/child_process.h"
#include "bench/loadtest/client_fleet.h"
#include "bench/loadtest/cpu_usage.h"
#include "bench/loadtest/largest_holding.h"
#include "client/connection.h"
#include "posecast/version.h"

using namespace posecast;
using namespace std::chrono_literals;
using nlohmann::json;

namespace {

struct Options {
  int avatars = 100;
  std::string file;  // glTF for the avatars (default: built-in demo)
  int clients = 10, per_client = 10;
  std::string encoding = "TRS_Q";
  int hz = 30;
  double seconds = 10, warmup = 1;
  std::string host;  // set: measure an existing server
  uint16_t port = 7400;
  std::string transport = "tcp";  // of the fleet; stats always over TCP
  uint16_t http_port = 7480;      // of --host, for --transport ws
  bool json = false, sweep = false, sweep_clients = false, sweep_tick_threads = false;
  bool bare = false;  // then the same fleet against the bare bound (bare_server.h)
  std::optional<int> tick_threads;  // the server's --tick-threads; unset: its default
  std::optional<int> io_threads;    // the server's --io-threads; unset: its default
  double budget = 0.5;  // fraction of the period for the tick p99
  std::optional<double> tick_budget;  // the server's --tick-budget (percent; 0 = off); unset: its default
  int64_t max_late = -1, max_dropped = -1;
  std::string server_bin;
  std::vector<int> server_cpus, fleet_cpus;  // empty: not pinned
};

struct Measurement {
  int avatars = 0, clients = 0;
  json server, fleet;
  loadtest::StageCpu server_cpu;  // measured seconds, by stage (a started server only)
  bool ok = false;  // the run completed
  std::string error;
};

std::string scene_for_file(const std::string& file, int n) {
  const auto path = std::filesystem::temp_directory_path() / fmt::format("posecast-loadtest-{}.json", getpid());
  json scene{{"avatars", json::array()}};
  for (int i = 0; i < n; ++i)  // phases spread (golden ratio) so avatars are not in lockstep
    scene["avatars"].push_back({{"name", fmt::format("load-{}", i)}, {"file", std::filesystem::absolute(file).string()},
                                {"phase", std::fmod(i * 0.6180339887, 1.0) * 3.0}});
  std::ofstream(path) << scene.dump();
  return path.string();
}

client::ClientResult<json> request_stats(client::Connection& c, bool reset) {
  proto::ControlRequest r;
  r.type = proto::RequestType::kStats;
  r.reset = reset;
  if (auto s = c.send_request(r); !s) return client::ClientFail(std::move(s.error()));
  return c.await_reply("stats", 5000ms, [](const client::Message&) {});
}

// This binary in --fleet mode, against host:port.
std::vector<std::string> fleet_argv(const Options& o, const std::string& host, uint16_t port, uint16_t http_port, int avatars,
                                    int clients) {
  return {loadtest::self_dir() + "/posecast-loadtest", "--fleet", "--host", host, "--port", std::to_string(port),
          "--clients", std::to_string(clients), "--per-client", std::to_string(o.per_client), "--avatars", std::to_string(avatars),
          "--encoding", o.encoding, "--warmup", std::to_string(o.warmup), "--seconds", std::to_string(o.seconds),
          "--transport", o.transport, "--http-port", std::to_string(http_port)};
}

Measurement measure(const Options& o, int avatars, int clients, bool progress) {
  Measurement m;
  m.avatars = avatars;
  m.clients = clients;
  loadtest::ChildProcess server;
  std::string host = o.host.empty() ? "127.0.0.1" : o.host;
  uint16_t port = o.port, http_port = o.http_port;
  std::string scene;
  if (o.host.empty()) {
    std::vector<std::string> argv = {o.server_bin, "--port", "0", "--http-port", o.transport == "ws" ? "0" : "off",
                                     "--hz", std::to_string(o.hz), "--quiet",
                                     "--max-clients", std::to_string(clients + 16),
                                     // The fleet connects from one address, and a load test measures the
                                     // tick and the fan-out, not the per-client safety limits.
                                     "--max-per-address", "0", "--client-budget", "1GiB", "--memory-budget", "16GiB"};
    // The fleet learns the UDP port from its subscribed replies.
    if (o.transport == "udp") argv.insert(argv.end(), {"--udp-port", "0"});
    // A sweep measures what the tick costs at full rate (the avatars that
    // hold, BENCHMARKS.md), so the level of detail is off unless asked for.
    const std::optional<double> tick_budget = o.tick_budget ? o.tick_budget
                                              : o.sweep || o.sweep_clients || o.sweep_tick_threads ? std::optional<double>(0)
                                                                                                   : std::nullopt;
    if (tick_budget) argv.insert(argv.end(), {"--tick-budget", fmt::format("{}", *tick_budget)});
    if (o.tick_threads) argv.insert(argv.end(), {"--tick-threads", std::to_string(*o.tick_threads)});
    if (o.io_threads) argv.insert(argv.end(), {"--io-threads", std::to_string(*o.io_threads)});
    if (o.file.empty()) argv.insert(argv.end(), {"--demo", std::to_string(avatars)});
    else argv.insert(argv.end(), {"--config", scene = scene_for_file(o.file, avatars)});
    if (!server.start(argv, true, o.server_cpus)) return m.error = "cannot start " + o.server_bin, m;
    auto line = server.read_line(120s);
    unsigned p = 0;
    if (!line || std::sscanf(line->c_str(), "listening on %*[^:]:%u", &p) != 1)
      return m.error = "the server did not start (" + o.server_bin + ")", m;
    port = uint16_t(p);
    if (o.transport == "ws") {
      auto http = server.read_line(10s);
      if (!http || std::sscanf(http->c_str(), "http on %*[^:]:%u", &p) != 1)
        return m.error = "the server printed no `http on` line", m;
      http_port = uint16_t(p);
    }
  }
  client::Connection stats;
  if (auto c = stats.connect(host, port, 5000ms); !c) return m.error = c.error().message, m;
  if (auto w = stats.handshake("loadtest-stats", 5000ms); !w) return m.error = w.error().message, m;
  if (!o.host.empty()) {  // an existing server: its avatars
    proto::ControlRequest list;
    list.type = proto::RequestType::kList;
    (void)stats.send_request(list);
    auto l = stats.await_reply("avatars", 5000ms, [](const client::Message&) {});
    if (!l) return m.error = l.error().message, m;
    m.avatars = avatars = int((*l)["total"].get<uint64_t>());
  }
  loadtest::ChildProcess fleet;
  if (clients > 0 && !fleet.start(fleet_argv(o, host, port, http_port, avatars, clients), false, o.fleet_cpus))
    return m.error = "cannot start the client fleet", m;
  std::this_thread::sleep_for(std::chrono::duration<double>(o.warmup));
  // The server's dropped_frames counts from its start; the measured window's
  // are those after this (the fleet connecting and taking its SKELETONs is
  // the warm-up's, as the bare bound's window leaves it out too).
  const auto at_start = request_stats(stats, true);
  if (!at_start) return m.error = at_start.error().message, m;
  const uint64_t dropped_at_start = (*at_start)["dropped_frames"].get<uint64_t>();
  const auto threads_before = o.host.empty() ? loadtest::thread_cpu(server.pid()) : std::map<pid_t, loadtest::ThreadCpu>{};
  const auto start = std::chrono::steady_clock::now();
  // Avatars per update rate (level of detail), sampled once a second: the
  // mean over the run, and its range, say how far the budget degraded.
  std::array<double, 3> rate_sum{};
  std::array<uint64_t, 3> rate_min{UINT64_MAX, UINT64_MAX, UINT64_MAX}, rate_max{};
  int samples = 0;
  const auto sample_rates = [&](const json& r) {
    if (!r.contains("lod")) return;  // a server without level of detail
    const char* names[3] = {"1", "2", "4"};
    for (std::size_t k = 0; k < 3; ++k) {
      const uint64_t n = r["lod"]["avatars_by_rate"][names[k]].get<uint64_t>();
      rate_sum[k] += double(n);
      rate_min[k] = std::min(rate_min[k], n);
      rate_max[k] = std::max(rate_max[k], n);
    }
    ++samples;
  };
  const auto window = std::chrono::duration_cast<std::chrono::steady_clock::duration>(std::chrono::duration<double>(o.seconds));
  for (int s = 1; std::chrono::steady_clock::now() - start < window; ++s) {
    // The last sample at the window's end, while the fleet still reads.
    std::this_thread::sleep_for(std::min<std::chrono::steady_clock::duration>(1s, window - (std::chrono::steady_clock::now() - start)));
    auto r = request_stats(stats, false);
    if (!r) return m.error = r.error().message, m;
    sample_rates(*r);
    if (!progress) continue;
    const json& sr = (*r)["since_reset"];
    std::cerr << fmt::format("loadtest: N={} M={}  {:.0f}/{:.0f} s  tick p99 {:.0f} us  late {}  clients {}  {:.2f} MB/s  dropped {}\n",
                             avatars, clients, std::min(double(s), o.seconds), o.seconds, sr["tick_us_p99"].get<double>(),
                             sr["late_ticks"].get<uint64_t>(), (*r)["clients"].get<int>(), (*r)["bytes_per_s"].get<double>() / 1e6,
                             (*r)["dropped_frames"].get<uint64_t>() - dropped_at_start);
  }
  auto final_stats = request_stats(stats, false);
  if (!final_stats) return m.error = final_stats.error().message, m;
  if (o.host.empty()) m.server_cpu = loadtest::stage_cpu(server.pid(), threads_before, loadtest::thread_cpu(server.pid()));
  m.server = *final_stats;
  m.server["dropped_frames"] = m.server["dropped_frames"].get<uint64_t>() - dropped_at_start;
  if (samples > 0) {
    json by_rate = json::object();
    const char* names[3] = {"1", "2", "4"};
    for (std::size_t k = 0; k < 3; ++k)
      by_rate[names[k]] = {{"mean", rate_sum[k] / samples}, {"min", rate_min[k]}, {"max", rate_max[k]}};
    m.server["lod_over_run"] = std::move(by_rate);
  }
  if (clients > 0) {
    const std::string out = fleet.read_all(30s);
    fleet.wait(5s);
    m.fleet = json::parse(out, nullptr, false);
    if (!m.fleet.is_object()) return m.error = "the client fleet gave no result", m;
  }
  stats.close();
  if (o.host.empty()) {
    const int code = server.stop(3s);
    if (code != 0) m.error = fmt::format("the server exited with {} on SIGTERM", code);
    if (!scene.empty()) std::filesystem::remove(scene);
  }
  m.ok = m.error.empty();
  return m;
}

// The same fleet against the bare bound (bare_server.h), pinned as the
// server would be; its window opens and closes when measure() would reset
// and read the server's stats.
struct BareMeasurement {
  json server, fleet;
  std::string error;
};

BareMeasurement measure_bare(const Options& o) {
  BareMeasurement m;
  loadtest::ChildProcess bare;
  const std::vector<std::string> argv = {loadtest::self_dir() + "/posecast-loadtest", "--bare-server", "--avatars",
                                         std::to_string(o.avatars), "--hz", std::to_string(o.hz)};
  if (!bare.start(argv, true, o.server_cpus)) return m.error = "cannot start the bare server", m;
  auto line = bare.read_line(120s);
  unsigned p = 0;
  if (!line || std::sscanf(line->c_str(), "listening on %*[^:]:%u", &p) != 1) return m.error = "the bare server did not start", m;
  loadtest::ChildProcess fleet;
  if (!fleet.start(fleet_argv(o, "127.0.0.1", uint16_t(p), 0, o.avatars, o.clients), false, o.fleet_cpus))
    return m.error = "cannot start the client fleet", m;
  std::this_thread::sleep_for(std::chrono::duration<double>(o.warmup));
  ::kill(bare.pid(), SIGUSR1);
  std::this_thread::sleep_for(std::chrono::duration<double>(o.seconds));
  ::kill(bare.pid(), SIGUSR2);
  m.fleet = json::parse(fleet.read_all(30s), nullptr, false);
  fleet.wait(5s);
  if (const int code = bare.stop(3s); code != 0) return m.error = fmt::format("the bare server exited with {}", code), m;
  m.server = json::parse(bare.read_all(5s), nullptr, false);
  if (!m.server.is_object() || !m.fleet.is_object()) m.error = "the bare server or the fleet gave no result";
  return m;
}

// --bare: posecast's fan-out beside the bound, per frame the fleet received.
json bare_comparison(const Options& o, const json& posecast, const BareMeasurement& bare) {
  const double seconds = o.seconds;
  const double posecast_frames = posecast["fleet"]["frames"].get<double>(), bare_frames = bare.fleet["frames"].get<double>();
  const json& share = posecast["server_cpu_share"];
  const double io_s = share["io"].get<double>() * seconds;
  // `tick` holds the tick thread and its workers (`tick_workers` is their part of it).
  const double server_s = io_s + (share["tick"].get<double>() + share["other"].get<double>()) * seconds;
  auto per = [](double s, double frames) { return frames > 0 ? s * 1e6 / frames : 0.0; };
  const double bare_per_frame = per(bare.server["cpu_s"].get<double>(), bare_frames);
  const double io_per_frame = per(io_s, posecast_frames);
  // The kernel's part of each: both make the same sends, so their kernel
  // parts are expected alike and the user-space parts (posecast's own code
  // beside the bound's loop) to differ; reported, not assumed.
  return {{"bare", bare.server},
          {"bare_fleet", bare.fleet},
          {"bare_cpu_us_per_frame", bare_per_frame},
          {"bare_system_us_per_frame", per(bare.server["cpu_system_s"].get<double>(), bare_frames)},
          {"io_thread_cpu_us_per_frame", io_per_frame},
          {"io_thread_system_us_per_frame", per(share["io_system"].get<double>() * seconds, posecast_frames)},
          {"server_cpu_us_per_frame", per(server_s, posecast_frames)},
          {"io_thread_over_bare", bare_per_frame > 0 ? io_per_frame / bare_per_frame : 0.0}};
}

json to_json(const Options& o, const Measurement& m) {
  const json& sr = m.server["since_reset"];
  json j{{"avatars", m.avatars}, {"clients", m.clients}, {"per_client", o.per_client}, {"encoding", o.encoding},
         {"transport", o.transport}, {"hz", o.hz},
         {"tick_threads", o.tick_threads ? json(*o.tick_threads) : json(nullptr)},
         {"io_threads", o.io_threads ? json(*o.io_threads) : json(nullptr)},
         {"seconds", o.seconds},
         {"budget_us", o.budget * 1e6 / o.hz},
         {"ticks", sr["ticks"]},
         {"tick_us_p50", sr["tick_us_p50"]}, {"tick_us_p99", sr["tick_us_p99"]}, {"tick_us_max", sr["tick_us_max"]},
         {"tick_jitter_us_p99", sr["tick_jitter_us_p99"]},
         // A server before --io-threads has no fan-out times: 0.
         {"fanout_us_p50", sr.value("fanout_us_p50", 0.0)}, {"fanout_us_p99", sr.value("fanout_us_p99", 0.0)},
         {"fanout_us_max", sr.value("fanout_us_max", 0.0)},
         {"late_ticks", sr["late_ticks"]}, {"skipped_ticks", sr["skipped_ticks"]},
         {"dropped_frames", m.server["dropped_frames"]}, {"bytes_per_s", m.server["bytes_per_s"]},
         {"cpu_us_per_tick", m.server["cpu_us_per_tick"]}, {"rss_bytes", m.server["rss_bytes"]}};
  if (m.server.contains("udp")) j["udp"] = m.server["udp"];
  if (o.host.empty()) {  // CPU per stage over the measured seconds, as a share of one core
    const double s = o.seconds;
    j["server_cpu_share"] = {{"tick", m.server_cpu.tick / s}, {"tick_workers", m.server_cpu.tick_workers / s},
                             {"io", m.server_cpu.io / s}, {"io_writers", m.server_cpu.io_writers / s},
                             {"io_system", m.server_cpu.io_system / s}, {"other", m.server_cpu.other / s}};
  }
  j["server_cpus"] = o.server_cpus;
  j["fleet_cpus"] = o.fleet_cpus;
  if (m.server.contains("lod")) {
    j["lod"] = m.server["lod"];
    if (m.server.contains("lod_over_run")) j["lod"]["avatars_by_rate_over_run"] = m.server["lod_over_run"];
  }
  if (m.fleet.is_object()) {
    j["fleet"] = m.fleet;
    // What one subscription costs as the clients receive it: payload bytes
    // (POSE messages with their framing; datagrams), without IP, TCP or UDP headers.
    const double subscriptions = m.fleet["expected"].get<double>() / (o.hz * o.seconds);
    j["fleet_bytes_per_s_per_subscription"] = subscriptions > 0 ? m.fleet["bytes"].get<double>() / o.seconds / subscriptions : 0.0;
  }
  return j;
}

void print_text(const json& j) {
  fmt::print("posecast-loadtest: {} avatars, {} clients x {} avatars {} over {}, {} Hz, {:.0f} s ({} ticks)\n",
             j["avatars"].get<int>(), j["clients"].get<int>(), j["per_client"].get<int>(), j["encoding"].get<std::string>(),
             j["transport"].get<std::string>(), j["hz"].get<int>(),
             j["seconds"].get<double>(), j["ticks"].get<uint64_t>());
  fmt::print("  tick      p50 {:.0f} us  p99 {:.0f} us  max {:.0f} us  (budget {:.0f} us)  tick jitter p99 {:.0f} us\n",
             j["tick_us_p50"].get<double>(), j["tick_us_p99"].get<double>(), j["tick_us_max"].get<double>(),
             j["budget_us"].get<double>(), j["tick_jitter_us_p99"].get<double>());
  fmt::print("  fan-out   round p50 {:.0f} us  p99 {:.0f} us  max {:.0f} us (TCP and WebSocket, notification to last write)\n",
             j["fanout_us_p50"].get<double>(), j["fanout_us_p99"].get<double>(), j["fanout_us_max"].get<double>());
  fmt::print("  late ticks {}  skipped {}  dropped frames {}\n", j["late_ticks"].get<uint64_t>(), j["skipped_ticks"].get<uint64_t>(),
             j["dropped_frames"].get<uint64_t>());
  if (j.contains("lod")) {
    const json& l = j["lod"];
    fmt::print("  lod       tick budget {:.0f} us (0: off), smoothed tick {:.0f} us; avatars by update rate at the end: "
               "every tick {}, every 2nd {}, every 4th {}\n",
               l["tick_budget_us"].get<double>(), l["smoothed_tick_us"].get<double>(), l["avatars_by_rate"]["1"].get<uint64_t>(),
               l["avatars_by_rate"]["2"].get<uint64_t>(), l["avatars_by_rate"]["4"].get<uint64_t>());
    if (l.contains("avatars_by_rate_over_run")) {
      const json& o = l["avatars_by_rate_over_run"];
      fmt::print("            over the run (mean, min-max of 1 s samples): every tick {:.0f} ({}-{}), every 2nd {:.0f} ({}-{}), "
                 "every 4th {:.0f} ({}-{})\n",
                 o["1"]["mean"].get<double>(), o["1"]["min"].get<uint64_t>(), o["1"]["max"].get<uint64_t>(),
                 o["2"]["mean"].get<double>(), o["2"]["min"].get<uint64_t>(), o["2"]["max"].get<uint64_t>(),
                 o["4"]["mean"].get<double>(), o["4"]["min"].get<uint64_t>(), o["4"]["max"].get<uint64_t>());
    }
  }
  if (j["transport"] == "udp")
    fmt::print("  udp       {} frames, {} datagrams, {} bytes sent; {} send drops (socket buffer full)\n",
               j["udp"]["frames_sent"].get<uint64_t>(), j["udp"]["datagrams_sent"].get<uint64_t>(),
               j["udp"]["bytes_sent"].get<uint64_t>(), j["udp"]["send_dropped"].get<uint64_t>());
  fmt::print("  server    {:.2f} MB/s out  cpu {:.0f} us/tick  rss {:.1f} MB\n", j["bytes_per_s"].get<double>() / 1e6,
             j["cpu_us_per_tick"].get<double>(), j["rss_bytes"].get<double>() / 1e6);
  if (j.contains("server_cpu_share")) {
    const json& c = j["server_cpu_share"];
    fmt::print("  stages    tick threads {:.0f} % (workers {:.0f} %)  I/O threads {:.0f} % (of it: writers {:.0f} %, the kernel {:.0f} %)  "
               "other threads {:.0f} % of a core{}\n",
               100 * c["tick"].get<double>(), 100 * c["tick_workers"].get<double>(), 100 * c["io"].get<double>(),
               100 * c["io_writers"].get<double>(), 100 * c["io_system"].get<double>(), 100 * c["other"].get<double>(),
               j["server_cpus"].empty() ? "" : fmt::format("  (server on CPU {})", fmt::join(j["server_cpus"].get<std::vector<int>>(), ",")));
  }
  if (j.contains("bare_bound")) {
    const json& b = j["bare_bound"];
    const json& bf = b["bare_fleet"];
    fmt::print("  bare bound  epoll + writev, the same fleet right after: frames {} of {} (min client {:.1f} %), gaps {}, "
               "dropped {}, missed ticks {}, cpu {:.2f} us per frame ({:.2f} in the kernel)\n",
               bf["frames"].get<uint64_t>(), bf["expected"].get<uint64_t>(), 100 * bf["min_client_ratio"].get<double>(),
               bf["gaps"].get<uint64_t>(), b["bare"]["dropped_frames"].get<uint64_t>(), b["bare"]["missed_ticks"].get<uint64_t>(),
               b["bare_cpu_us_per_frame"].get<double>(), b["bare_system_us_per_frame"].get<double>());
    fmt::print("  fan-out     I/O threads {:.2f} us per frame received ({:.2f} in the kernel; {:.2f} x the bound); "
               "the whole server {:.2f} us\n",
               b["io_thread_cpu_us_per_frame"].get<double>(), b["io_thread_system_us_per_frame"].get<double>(),
               b["io_thread_over_bare"].get<double>(), b["server_cpu_us_per_frame"].get<double>());
  }
  if (j.contains("fleet")) {
    const json& f = j["fleet"];
    fmt::print("  received  {:.0f} bytes/s per subscription (payload)\n", j["fleet_bytes_per_s_per_subscription"].get<double>());
    fmt::print("  clients   {} of {} connected, frames {} of {} expected (min client {:.1f} %), gaps {}, arrival jitter p99 {:.2f} ms, "
               "client cpu {:.2f} s\n",
               f["connected"].get<int>(), f["clients"].get<int>(), f["frames"].get<uint64_t>(), f["expected"].get<uint64_t>(),
               100 * f["min_client_ratio"].get<double>(), f["gaps"].get<uint64_t>(), f["arrival_jitter_us_p99"].get<double>() / 1000,
               f["cpu_s"].get<double>());
  }
}

// A step of a sweep holds when the tick p99 is within budget and nothing was late or dropped.
bool holds(const Options& o, const Measurement& m, bool clients_matter) {
  if (!m.ok) return false;
  const json& sr = m.server["since_reset"];
  bool ok = sr["tick_us_p99"].get<double>() <= o.budget * 1e6 / o.hz;
  if (clients_matter) {
    ok &= sr["late_ticks"].get<uint64_t>() == 0 && m.server["dropped_frames"].get<uint64_t>() == 0;
    if (o.transport == "udp") ok &= m.server["udp"]["send_dropped"].get<uint64_t>() == 0;
    if (m.fleet.is_object()) ok &= m.fleet["gaps"].get<uint64_t>() == 0 && m.fleet["min_client_ratio"].get<double>() >= 0.98;
  }
  return ok;
}

// The bare bound's step holds as posecast's does, less the tick's p99 (the
// bound has no tick to time): no missed tick (its late tick), no drop, no
// gap, every client at least 98 % of its frames.
bool bare_holds(const BareMeasurement& b) {
  return b.error.empty() && b.server["missed_ticks"].get<uint64_t>() == 0 && b.server["dropped_frames"].get<uint64_t>() == 0 &&
         b.fleet["gaps"].get<uint64_t>() == 0 && b.fleet["min_client_ratio"].get<double>() >= 0.98;
}

// --sweep-clients --bare: the bound swept the same way beside posecast, for
// the issue's "what posecast holds within 90 % of what the bound holds
// on the same machine in the same run". Bisected to 2.5 % rather than 5 %,
// so that the ratio is known to a few percent.
constexpr double kSweepResolution = 0.05, kBareSweepResolution = 0.025;

int sweep(Options o, bool over_clients) {
  o.seconds = std::max(o.seconds, 300.0 / o.hz + 0.5);  // at least 300 ticks per step
  const bool bare = o.bare && over_clients;
  const double resolution = bare ? kBareSweepResolution : kSweepResolution;
  json steps = json::array();
  auto run = [&](int value) {
    const Measurement m = over_clients ? measure(o, o.avatars, value, false) : measure(o, value, o.clients, false);
    const bool ok = holds(o, m, over_clients);
    const json j = m.ok ? to_json(o, m) : json{{"error", m.error}};
    steps.push_back({{over_clients ? "clients" : "avatars", value}, {"holds", ok}, {"result", j}});
    std::cerr << fmt::format("sweep: {}={:<6} tick p99 {:>7.0f} us (budget {:.0f})  late {}  dropped {}  -> {}\n",
                             over_clients ? "M" : "N", value, m.ok ? j["tick_us_p99"].get<double>() : -1.0, o.budget * 1e6 / o.hz,
                             m.ok ? j["late_ticks"].get<uint64_t>() : 0, m.ok ? j["dropped_frames"].get<uint64_t>() : 0,
                             ok ? "holds" : (m.ok ? "over" : m.error));
    return ok;
  };
  json bare_steps = json::array();
  std::string bare_error;  // a step of the bound that did not run ends the sweep: it measured nothing
  auto run_bare = [&](int clients) {
    Options b = o;
    b.clients = clients;
    const BareMeasurement m = measure_bare(b);
    if (!m.error.empty()) return bare_error = m.error, false;
    const bool ok = bare_holds(m);
    bare_steps.push_back({{"clients", clients}, {"holds", ok}, {"bare", m.server}, {"bare_fleet", m.fleet}});
    std::cerr << fmt::format("sweep: the bare bound, M={:<6} missed ticks {}  dropped {}  gaps {}  -> {}\n", clients,
                             m.server["missed_ticks"].get<uint64_t>(), m.server["dropped_frames"].get<uint64_t>(),
                             m.fleet["gaps"].get<uint64_t>(), ok ? "holds" : "over");
    return ok;
  };
  loadtest::LargestHolding search(over_clients ? o.clients : o.avatars, resolution), bare_search(o.clients, resolution);
  // With --bare, posecast's and the bound's steps alternate, so that a
  // machine that drifts (a shared VM's speed varies by tens of percent over
  // minutes) moves both searches alike.
  while (!search.done() || (bare && !bare_search.done())) {
    if (!search.done()) search.record(run(search.next()));
    if (bare && !bare_search.done()) bare_search.record(run_bare(bare_search.next()));
    if (!bare_error.empty()) {
      std::cerr << "posecast-loadtest: --bare: " << bare_error << "\n";
      return 2;
    }
  }
  const int lo = search.lo, hi = search.hi;
  json result{{"sweep", over_clients ? "clients" : "avatars"}, {"largest_holding", lo}, {"smallest_over", hi},
              {"encoding", o.encoding}, {"transport", o.transport}, {"hz", o.hz},
              {"budget_fraction", o.budget}, {"steps", steps}};
  if (bare) {
    result["bare"] = {{"largest_holding", bare_search.lo}, {"smallest_over", bare_search.hi}, {"steps", bare_steps}};
    result["held_over_bare"] = bare_search.lo > 0 ? json(double(lo) / bare_search.lo) : json(nullptr);  // null: the bound held no step
  }
  if (o.json) std::cout << result.dump() << "\n";
  else fmt::print("posecast-loadtest: the largest {} that holds at {} Hz ({} , p99 tick <= {:.0f} % of the period{}): {}\n",
                  over_clients ? "client count" : "avatar count", o.hz, o.encoding, o.budget * 100,
                  over_clients ? ", no late tick, no drop" : "", lo);
  if (bare && !o.json) {
    const int bare_lo = bare_search.lo, bare_hi = bare_search.hi;
    if (bare_lo == 0)
      fmt::print("  the bare bound, the same fleet: held no step ({} over)\n", bare_hi);
    else
      fmt::print("  the bare bound, the same fleet: holds {}{}; posecast holds {:.1f} % of it{}\n", bare_lo,
                 bare_hi > 0 ? fmt::format(" ({} over)", bare_hi) : std::string(" (none over)"), 100.0 * lo / bare_lo,
                 hi > 0 && bare_hi > 0
                     ? fmt::format(" (between {:.1f} and {:.1f} % with the steps over)", 100.0 * lo / bare_hi, 100.0 * hi / bare_lo)
                     : std::string());
  }
  return lo > 0 ? 0 : 1;
}

// One server per tick thread count, 1 .. max_threads, the same N avatars
// and fleet: the tick's median and p99 work, the late ticks, and the
// speedup of the median over one thread (the p99 on a shared machine is
// the noisier of the two).
int sweep_tick_threads(Options o, int max_threads) {
  json steps = json::array();
  double p50_one = 0;
  std::vector<std::string> rows;
  for (int t = 1; t <= max_threads; ++t) {
    o.tick_threads = t;
    const Measurement m = measure(o, o.avatars, o.clients, false);
    if (!m.ok) {
      std::cerr << "posecast-loadtest: tick threads " << t << ": " << m.error << "\n";
      return 2;
    }
    const json j = to_json(o, m);
    const double p50 = j["tick_us_p50"].get<double>(), p99 = j["tick_us_p99"].get<double>();
    if (t == 1) p50_one = p50;
    const double speedup = p50 > 0 ? p50_one / p50 : 0;
    steps.push_back({{"tick_threads", t}, {"speedup_p50", speedup}, {"result", j}});
    rows.push_back(fmt::format("  {:>7} {:>8} {:>10.0f} {:>10.0f} {:>10.0f} {:>6} {:>8.2f} {:>10.2f} {:>10.0f} {:>9.0f}", t, m.avatars,
                               p50, p99, j["tick_us_max"].get<double>(), j["late_ticks"].get<uint64_t>(), speedup, speedup / t,
                               100 * j["server_cpu_share"]["tick"].get<double>(),
                               100 * j["server_cpu_share"]["tick_workers"].get<double>()));
    std::cerr << "sweep:" << rows.back() << "\n";
  }
  if (o.json) {
    std::cout << json{{"sweep", "tick_threads"}, {"avatars", o.avatars}, {"encoding", o.encoding}, {"hz", o.hz}, {"steps", steps}}.dump()
              << "\n";
    return 0;
  }
  fmt::print("posecast-loadtest: {} avatars {} at {} Hz, {} clients, {:.0f} s per step (budget {:.0f} us)\n", o.avatars, o.encoding,
             o.hz, o.clients, o.seconds, o.budget * 1e6 / o.hz);
  fmt::print("  {:>7} {:>8} {:>10} {:>10} {:>10} {:>6} {:>8} {:>10} {:>10} {:>9}\n", "threads", "avatars", "p50 us", "p99 us",
             "max us", "late", "speedup", "per thread", "tick cpu %", "workers %");
  for (const std::string& r : rows) fmt::print("{}\n", r);
  return 0;
}

}  // namespace

int main(int argc, char** argv) {
  CLI::App app{"posecast-loadtest: measures tick throughput and fan-out of posecast-server"};
  app.set_version_flag("--version", posecast::version_line("posecast-loadtest"));
  Options o;
  loadtest::FleetOptions fleet;
  bool fleet_mode = false;
  app.add_option("--avatars", o.avatars, "Avatars the server plays (N)")->check(CLI::Range(1, 200000))->capture_default_str();
  app.add_option("--file", o.file, "glTF for the avatars (default: the built-in demo)")->check(CLI::ExistingFile);
  app.add_option("--clients", o.clients, "Client connections (M), in a separate process")->check(CLI::Range(0, 100000))->capture_default_str();
  app.add_option("--per-client", o.per_client, "Avatars each client subscribes to (K; 0 = all)")->check(CLI::Range(0, 100000))->capture_default_str();
  app.add_option("--encoding", o.encoding, "MAT43_F32 | TRS_F32 | TRS_Q")->check(CLI::IsMember({"MAT43_F32", "TRS_F32", "TRS_Q"}))->capture_default_str();
  app.add_option("--hz", o.hz, "Tick rate")->check(CLI::Range(24, 240))->capture_default_str();
  app.add_option("--seconds", o.seconds, "Measured seconds per run")->check(CLI::Range(0.5, 3600.0))->capture_default_str();
  app.add_option("--warmup", o.warmup, "Seconds before measuring")->check(CLI::Range(0.0, 60.0))->capture_default_str();
  app.add_option("--host", o.host, "Measure an existing server instead of starting one");
  app.add_option("--port", o.port, "Port of --host")->capture_default_str();
  app.add_option("--transport", o.transport,
                 "How the fleet connects: tcp, ws (WebSocket /stream on the HTTP port), or udp (TRS_Q frames as "
                 "datagrams with deltas, PROTOCOL.md §12; control on TCP)")
      ->check(CLI::IsMember({"tcp", "ws", "udp"}))
      ->capture_default_str();
  app.add_option("--http-port", o.http_port, "HTTP port of --host, for --transport ws")->capture_default_str();
  app.add_flag("--json", o.json, "Machine-readable output on stdout");
  app.add_flag("--sweep", o.sweep, "Double N, then bisect, until the tick p99 exceeds the budget");
  app.add_flag("--sweep-clients", o.sweep_clients, "The same for M, with N fixed (no late tick, no drop)");
  // The server checks the upper bound (kMaxTickThreads) and says so.
  app.add_option("--tick-threads", o.tick_threads, "The started server's --tick-threads (default: the server's)")
      ->check(CLI::PositiveNumber);
  app.add_option("--io-threads", o.io_threads, "The started server's --io-threads (default: the server's)")
      ->check(CLI::PositiveNumber);
  app.add_flag("--sweep-tick-threads", o.sweep_tick_threads,
               "Measure N avatars with 1, 2, ... --tick-threads tick threads (default: the CPUs of --server-cpus, else "
               "this machine's) and print the speedup of the tick's median");
  app.add_option("--budget", o.budget, "Tick p99 budget as a fraction of the period")->check(CLI::Range(0.01, 1.0))->capture_default_str();
  app.add_option("--tick-budget", o.tick_budget,
                 "The server's level-of-detail budget, percent of the period (0 = off; default: the server's, 50; off for the sweeps)")
      ->check(CLI::Range(0.0, 100.0));
  app.add_option("--max-late", o.max_late, "Exit 1 when more ticks than this were late");
  app.add_option("--max-dropped", o.max_dropped, "Exit 1 when more frames than this were dropped in the measured seconds");
  std::string server_cpus, fleet_cpus;
  app.add_option("--server-cpus", server_cpus, "Pin the started server to these CPUs (e.g. 0 or 0-3,6)");
  app.add_option("--fleet-cpus", fleet_cpus, "Pin the client fleet to these CPUs");
  app.add_option("--server-bin", o.server_bin, "posecast-server to start (default: beside this binary, else in its build tree)");
  app.add_flag("--bare", o.bare,
               "Then run the same fleet against a bare epoll + writev server sending the same frames (the fan-out's "
               "bound) and compare CPU per frame; with --sweep-clients, sweep the bound too and compare what each holds");
  bool bare_server_mode = false;
  app.add_flag("--fleet", fleet_mode, "(internal) run as the client fleet process")->group("");
  app.add_flag("--bare-server", bare_server_mode, "(internal) run as the bare bound")->group("");
  try {
    app.parse(argc, argv);
  } catch (const CLI::CallForHelp& e) {
    return app.exit(e);
  } catch (const CLI::CallForVersion& e) {
    return app.exit(e);
  } catch (const CLI::ParseError& e) {
    app.exit(e);
    return 2;
  }
  for (auto [text, out, flag] : {std::tuple{&server_cpus, &o.server_cpus, "--server-cpus"},
                                 std::tuple{&fleet_cpus, &o.fleet_cpus, "--fleet-cpus"}}) {
    if (text->empty()) continue;
    auto cpus = loadtest::parse_cpu_list(*text);
    std::string why = cpus ? loadtest::unavailable_cpus(*cpus) : cpus.error();
    if (!why.empty()) {
      std::cerr << "posecast-loadtest: " << flag << ": " << why << "\n";
      return 2;
    }
    *out = std::move(*cpus);
  }
  loadtest::raise_file_limit();
  if (bare_server_mode) {
    try {
      std::cout << loadtest::run_bare_server({.avatars = o.avatars, .hz = o.hz}).dump() << std::endl;
    } catch (const std::exception& e) {
      std::cerr << "posecast-loadtest bare server: " << e.what() << "\n";
      return 2;
    }
    return 0;
  }
  if (fleet_mode) {
    fleet.host = o.host.empty() ? "127.0.0.1" : o.host;
    fleet.port = o.port;
    if (o.transport == "ws") fleet.ws_port = o.http_port;
    fleet.udp = o.transport == "udp";
    fleet.clients = o.clients;
    fleet.per_client = o.per_client;
    fleet.avatars = o.avatars;
    fleet.encoding = o.encoding;
    fleet.warmup_s = o.warmup;
    fleet.seconds = o.seconds;
    try {
      std::cout << loadtest::run_fleet(fleet).dump() << std::endl;
    } catch (const std::exception& e) {
      std::cerr << "posecast-loadtest fleet: " << e.what() << "\n";
      return 2;
    }
    return 0;
  }
  // Installed, the server is beside the load test in bin/; in the build tree, in server/.
  if (o.server_bin.empty()) {
    o.server_bin = loadtest::self_dir() + "/posecast-server";
    if (!std::filesystem::exists(o.server_bin)) o.server_bin = loadtest::self_dir() + "/../server/posecast-server";
  }
  if (o.host.empty() && !std::filesystem::exists(o.server_bin)) {
    std::cerr << "posecast-loadtest: no server binary at " << o.server_bin << " (use --server-bin)\n";
    return 2;
  }
  if (o.sweep_tick_threads) {
    if (!o.host.empty() || o.sweep || o.sweep_clients) {
      std::cerr << "posecast-loadtest: --sweep-tick-threads starts its own servers: no --host, --sweep or --sweep-clients\n";
      return 2;
    }
    const int max_threads = o.tick_threads ? *o.tick_threads
                            : !o.server_cpus.empty() ? int(o.server_cpus.size())
                                                     : int(std::max(1u, std::thread::hardware_concurrency()));
    return sweep_tick_threads(o, max_threads);
  }
  if (o.bare && (!o.host.empty() || o.sweep || o.transport != "tcp" || o.encoding != "TRS_Q" || o.clients == 0)) {
    std::cerr << "posecast-loadtest: --bare compares a started server's TRS_Q fan-out over tcp with the bound: no --host, "
                 "--sweep (--sweep-clients sweeps both), other transport or encoding, and at least one client\n";
    return 2;
  }
  if (o.sweep || o.sweep_clients) return sweep(o, o.sweep_clients);
  const Measurement m = measure(o, o.avatars, o.clients, true);
  if (!m.ok) {
    std::cerr << "posecast-loadtest: " << m.error << "\n";
    return 2;
  }
  json j = to_json(o, m);
  if (o.bare) {
    std::cerr << "loadtest: the bare bound, the same fleet\n";
    const BareMeasurement b = measure_bare(o);
    if (!b.error.empty()) {
      std::cerr << "posecast-loadtest: --bare: " << b.error << "\n";
      return 2;
    }
    j["bare_bound"] = bare_comparison(o, j, b);
  }
  if (o.json) std::cout << j.dump() << "\n";
  else print_text(j);
  bool missed = false;
  if (o.max_late >= 0 && j["late_ticks"].get<int64_t>() > o.max_late) missed = true;
  if (o.max_dropped >= 0 && j["dropped_frames"].get<int64_t>() > o.max_dropped) missed = true;
  if (missed) std::cerr << "posecast-loadtest: a stated target (--max-late / --max-dropped) was missed\n";
  return missed ? 1 : 0;
}
