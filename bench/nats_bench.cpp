// bench_nats: end-to-end latency through NATS against a direct client, and
// the NATS traffic. One nats-server child process on a free loopback port;
// P publishers of N demo avatars each and E edge relays, in this process;
// per edge C clients, each subscribed (TRS_Q) to K avatars spread over every
// publisher; per publisher one direct client subscribed to K of its avatars.
// Latency = client receive − the frame's tick deadline on its publisher,
// whose clock the client learns from the publisher's WELCOME (server_time_us;
// steady_clock is one clock for every thread here, so the only error is the
// WELCOME's own loopback delay, the same for both paths).
//   bench_nats [--publishers 2] [--avatars 100] [--edges 2] [--clients 20] [--per-client 10] [--seconds 10]
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstring>
#include <filesystem>
#include <map>
#include <mutex>
#include <thread>

#include <boost/asio/ip/tcp.hpp>
#include <fmt/format.h>

#include "client/connection.h"
#include "server/server_app.h"

using namespace posecast;
using namespace std::chrono_literals;
using Clock = std::chrono::steady_clock;

namespace {

uint16_t free_port() {
  boost::asio::io_context io;
  boost::asio::ip::tcp::acceptor a(io, {boost::asio::ip::make_address("127.0.0.1"), 0});
  return a.local_endpoint().port();
}

struct Node {
  std::unique_ptr<server::ServerApp> app;
  std::thread thread;
  uint16_t port = 0;
  Clock::time_point start;  // the tick clock's origin, from the WELCOME
  int hz = 30;
};

std::unique_ptr<Node> start_node(const std::string& url, int avatars, const std::string& prefix, const std::string& name) {
  std::vector<server::AvatarSpec> specs;
  if (avatars > 0) specs = server::demo_scene(avatars);
  for (std::size_t i = 0; i < specs.size(); ++i) specs[i].name = prefix + std::to_string(i);
  auto loaded = server::load_scene(specs);
  server::ServerOptions opt;
  opt.port = 0;
  opt.handle_signals = false;
  opt.log_connections = false;
  opt.nats_url = url;
  opt.nats_name = name;
  if (avatars > 0) opt.publish_scene = "bench";
  else opt.relay = server::NatsRelayOptions{.scene = "bench"};
  auto n = std::make_unique<Node>();
  n->app = std::make_unique<server::ServerApp>(*loaded, opt);
  if (auto r = n->app->open_nats(); !r) {
    fmt::print(stderr, "bench_nats: {}\n", r.error());
    std::exit(2);
  }
  n->port = n->app->listen().value_or(0);
  n->thread = std::thread([a = n->app.get()] { a->run(); });
  return n;
}

struct Latencies {
  std::mutex m;
  std::vector<double> us;
  uint64_t frames = 0;
};

// One client: subscribes to `names` and records each frame's latency against `origin`.
void run_client(uint16_t port, std::vector<std::string> names, Clock::time_point origin, int hz, Clock::time_point until,
                Latencies& out) {
  client::Connection c;
  if (!c.connect("127.0.0.1", port, 2000ms) || !c.handshake("bench", 2000ms)) return;
  proto::ControlRequest r;
  r.type = proto::RequestType::kSubscribe;
  r.avatars = {false, names};
  if (!c.send_request(r)) return;
  std::vector<double> mine;
  mine.reserve(1 << 16);
  const auto period = std::chrono::duration<double>(1.0 / hz);
  const auto warm = Clock::now() + 1s;  // subscribing, SKELETONs, first frames
  while (Clock::now() < until) {
    auto m = c.read(200ms);
    if (!m) continue;
    if (m->type != proto::MessageType::kPose || m->body.size() < 16) continue;
    const auto now = Clock::now();
    if (now < warm) continue;
    uint64_t tick = 0;
    for (int i = 0; i < 8; ++i) tick |= uint64_t(uint8_t(m->body[8 + i])) << (8 * i);
    const auto deadline = origin + std::chrono::duration_cast<Clock::duration>(period * double(tick));
    mine.push_back(std::chrono::duration<double, std::micro>(now - deadline).count());
  }
  std::lock_guard lock(out.m);
  out.us.insert(out.us.end(), mine.begin(), mine.end());
  out.frames += mine.size();
}

// The publisher's tick origin on this process's steady clock.
Clock::time_point origin_of(uint16_t port) {
  client::Connection c;
  (void)c.connect("127.0.0.1", port, 2000ms);
  auto w = c.handshake("bench-clock", 2000ms);
  const auto now = Clock::now();
  return w ? now - std::chrono::microseconds(w->server_time_us) : now;
}

double pct(std::vector<double>& v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(p * double(v.size())))];
}

}  // namespace

int main(int argc, char** argv) {
  int publishers = 2, avatars = 100, edges = 2, clients = 20, per_client = 10;
  double seconds = 10;
  for (int i = 1; i + 1 < argc; i += 2) {
    const std::string k = argv[i];
    const double v = std::atof(argv[i + 1]);
    if (k == "--publishers") publishers = int(v);
    else if (k == "--avatars") avatars = int(v);
    else if (k == "--edges") edges = int(v);
    else if (k == "--clients") clients = int(v);
    else if (k == "--per-client") per_client = int(v);
    else if (k == "--seconds") seconds = v;
    else return fmt::print(stderr, "bench_nats: unknown option {}\n", k), 2;
  }
  std::string binary;
  for (const char* p : {"/usr/sbin/nats-server", "/usr/bin/nats-server", "/usr/local/bin/nats-server"})
    if (::access(p, X_OK) == 0) binary = p;
  if (binary.empty()) return fmt::print(stderr, "bench_nats: no nats-server\n"), 2;
  const uint16_t nats_port = free_port();
  const pid_t nats = ::fork();
  if (nats == 0) {
    std::freopen("/dev/null", "w", stderr);
    ::execl(binary.c_str(), binary.c_str(), "-a", "127.0.0.1", "-p", std::to_string(nats_port).c_str(), nullptr);
    ::_exit(127);
  }
  std::this_thread::sleep_for(500ms);
  const std::string url = fmt::format("nats://127.0.0.1:{}", nats_port);
  std::vector<std::unique_ptr<Node>> pubs, edge_nodes;
  for (int p = 0; p < publishers; ++p) pubs.push_back(start_node(url, avatars, fmt::format("p{}-", p), fmt::format("pub{}", p)));
  for (int e = 0; e < edges; ++e) edge_nodes.push_back(start_node(url, -1, "", ""));
  std::this_thread::sleep_for(1500ms);  // edges describe every avatar
  std::vector<Clock::time_point> origins;
  for (auto& p : pubs) origins.push_back(origin_of(p->port));
  const auto until = Clock::now() + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(seconds + 1));
  Latencies direct, via_nats;
  std::vector<std::thread> threads;
  // Client k of an edge watches K avatars of one publisher (k mod P), spread over its avatars.
  for (int e = 0; e < edges; ++e)
    for (int k = 0; k < clients; ++k) {
      const int p = k % publishers;
      std::vector<std::string> names;
      for (int j = 0; j < per_client; ++j) names.push_back(fmt::format("p{}-{}", p, (k * per_client + j) % avatars));
      threads.emplace_back(run_client, edge_nodes[e]->port, names, origins[p], 30, until, std::ref(via_nats));
    }
  for (int p = 0; p < publishers; ++p) {
    std::vector<std::string> names;
    for (int j = 0; j < per_client; ++j) names.push_back(fmt::format("p{}-{}", p, j));
    threads.emplace_back(run_client, pubs[p]->port, names, origins[p], 30, until, std::ref(direct));
  }
  // Counters at the start of the window: late ticks and drops of the set-up
  // (loading, describing) are not the load's.
  uint64_t published0 = 0, bytes0 = 0, relayed0 = 0, late0 = 0, queue_full0 = 0, slow0 = 0, dropped0 = 0;
  for (auto& p : pubs) {
    const auto& s = p->app->stats();
    published0 += s.nats_published, bytes0 += s.nats_published_bytes, late0 += s.late_ticks, queue_full0 += s.nats_queue_full;
    dropped0 += s.dropped_frames;
  }
  for (auto& e : edge_nodes) relayed0 += e->app->stats().nats_relayed, slow0 += e->app->stats().nats_slow_consumer, dropped0 += e->app->stats().dropped_frames;
  const auto t0 = Clock::now();
  for (auto& t : threads) t.join();
  const double elapsed = std::chrono::duration<double>(Clock::now() - t0).count();
  uint64_t published = 0, bytes = 0, late = 0, queue_full = 0, relayed = 0, slow = 0, dropped = 0;
  for (auto& p : pubs) {
    const auto& s = p->app->stats();
    published += s.nats_published, bytes += s.nats_published_bytes, late += s.late_ticks, queue_full += s.nats_queue_full;
    dropped += s.dropped_frames;  // the direct clients'
  }
  for (auto& e : edge_nodes) {
    const auto& s = e->app->stats();
    relayed += s.nats_relayed, slow += s.nats_slow_consumer, dropped += s.dropped_frames;
  }
  fmt::print("publishers {} x {} avatars, edges {} x {} clients x {} avatars, {:.1f} s\n", publishers, avatars, edges, clients,
             per_client, elapsed);
  fmt::print("direct  frames {:7}  latency p50 {:7.0f} us  p99 {:7.0f} us\n", direct.frames, pct(direct.us, 0.5), pct(direct.us, 0.99));
  fmt::print("via NATS frames {:7}  latency p50 {:7.0f} us  p99 {:7.0f} us\n", via_nats.frames, pct(via_nats.us, 0.5), pct(via_nats.us, 0.99));
  fmt::print("NATS published {:.0f} msgs/s, {:.0f} bytes/s; relayed (all edges) {:.0f} msgs/s\n", double(published - published0) / elapsed,
             double(bytes - bytes0) / elapsed, double(relayed - relayed0) / elapsed);
  late -= late0, queue_full -= queue_full0, slow -= slow0, dropped -= dropped0;
  fmt::print("in the window: late ticks {}  publish queue full {}  edge slow-consumer events {}  client drops (edges and direct) {}\n",
             late, queue_full, slow, dropped);
  // The sweep's criterion (issue 15): no late tick and no drop anywhere.
  fmt::print("holds {}\n", late == 0 && queue_full == 0 && slow == 0 && dropped == 0 ? "yes" : "no");
  for (auto& n : edge_nodes) n->app->request_stop(), n->thread.join();
  for (auto& n : pubs) n->app->request_stop(), n->thread.join();
  ::kill(nats, SIGKILL);
  ::waitpid(nats, nullptr, 0);
  return 0;
}
