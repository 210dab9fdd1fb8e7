#include "server/server_app.h"

#include <unistd.h>

#include <map>
#include <random>

#include <boost/asio/post.hpp>
#include <fmt/format.h>

#include "server/log.h"
#include "server/tcp_session.h"

namespace posecast::server {

namespace asio = boost::asio;

namespace {

std::vector<std::unique_ptr<AvatarSim>> make_avatars(const std::vector<LoadedAvatar>& loaded) {
  std::vector<std::unique_ptr<AvatarSim>> out;
  out.reserve(loaded.size());
  // The instances of one file share its layout (AvatarSim's `like`).
  std::map<const anim::GltfAsset*, const AvatarSim*> last_of_file;
  for (std::size_t i = 0; i < loaded.size(); ++i) {
    const AvatarSim*& like = last_of_file[loaded[i].asset.get()];
    out.push_back(std::make_unique<AvatarSim>(uint32_t(i), loaded[i], like));
    like = out.back().get();
  }
  return out;
}

ServerOptions with_http_limits(ServerOptions o) {
  o.http.max_connections = o.max_clients;
  return o;
}

std::vector<std::map<std::string, std::string>> vmc_bone_maps(const std::vector<LoadedAvatar>& loaded) {
  std::vector<std::map<std::string, std::string>> out;
  for (const LoadedAvatar& a : loaded) out.push_back(a.spec.vmc_bones);
  return out;
}

std::vector<AvatarSim*> tick_list(const std::vector<std::unique_ptr<AvatarSim>>& avatars, bool relay) {
  std::vector<AvatarSim*> out;
  if (relay) return out;
  for (const auto& a : avatars) out.push_back(a.get());
  return out;
}

uint64_t random_server_id() {
  std::random_device rd;
  return (uint64_t(rd()) << 32) | rd();
}

}  // namespace

ServerApp::ServerApp(const std::vector<LoadedAvatar>& avatars, ServerOptions options)
    : options_(with_http_limits(std::move(options))),
      avatars_(make_avatars(avatars)),
      tick_avatars_(tick_list(avatars_, options_.relay.has_value())),
      server_id_(random_server_id()),
      tick_(tick_avatars_, commands_, notifier_, stats_, options_.hz, options_.stats_interval_s > 0 ? options_.stats_interval_s : 1.0,
            options_.tick_budget_percent, options_.tick_threads, options_.pin_tick_threads),
      registry_(io_, avatars_, stats_, options_.memory_budget_bytes,
                AdmissionLimits{options_.max_clients, options_.max_per_address}, options_.log_connections,
                options_.io_threads),
      scene_editor_(io_, avatars_, tick_avatars_, registry_, options_.assets, avatars),
      control_(avatars_, commands_, stats_, registry_.memory_budget(), tick_, server_id_, options_.stats_interval_s > 0 ? options_.stats_interval_s : 1.0),
      listener_(io_,
                [this](asio::ip::tcp::socket s) {
                  registry_.admit(std::make_shared<TcpSession>(std::move(s), registry_, control_, options_.session));
                }),
      http_content_{StaticFiles{}, AvatarFiles(avatars), control_, registry_, options_.hz, options_.tick_threads},
      http_(http_content_, options_.http, options_.session),
      http_listener_(io_, [this](asio::ip::tcp::socket s) { http_.serve(std::move(s)); }),
      vmc_(io_, avatars_, options_.hz),
      vmc_in_(io_, avatars_, vmc_bone_maps(avatars)),
      udp_(io_, avatars_, stats_),
      nats_(stats_),
      nats_publisher_(avatars_, stats_),
      nats_relay_(io_, avatars_, registry_, notifier_, stats_),
      tick_events_(io_, ::dup(notifier_.fd())),
      signals_(io_),
      stats_timer_(io_),
      stop_deadline_(io_) {
  // Registered here, not in run(): from now on a signal is queued for the
  // async_wait in run(), so main can check for a stop that came earlier
  // without one slipping through in between.
  if (options_.handle_signals) {
    signals_.add(SIGINT);
    signals_.add(SIGTERM);
  }
  scene_editor_.set_relay(options_.relay.has_value());
  scene_editor_.set_udp(&udp_);
  for (SceneObserver* o : std::initializer_list<SceneObserver*>{&udp_, &http_content_.avatars, &nats_publisher_, &vmc_})
    scene_editor_.add_observer(o);
  nats_relay_.set_udp(&udp_);
  control_.set_scene_editor(&scene_editor_);
  control_.set_io_threads(registry_.io_threads());
}

ServerApp::~ServerApp() {
  tick_.stop();
  nats_relay_.close();
  nats_publisher_.close();
  nats_.close();
}

tl::expected<void, std::string> ServerApp::open_nats() {
  if (options_.nats_url.empty()) return {};
  const std::string name = options_.nats_name.empty() ? fmt::format("posecast-{:016x}", server_id_) : options_.nats_name;
  if (auto c = nats_.connect(options_.nats_url, name, /*no_echo=*/true); !c) return c;
  if (options_.relay) {
    control_.set_relay(options_.relay->scene);
    return nats_relay_.open(nats_, *options_.relay);
  }
  if (options_.publish_scene)
    return nats_publisher_.open(nats_, {.scene = *options_.publish_scene, .kinds = options_.publish_kinds,
                                        .server_name = name, .server_id = server_id_, .hz = options_.hz});
  return {};
}

tl::expected<uint16_t, std::string> ServerApp::listen() {
  if (auto threads = check_tick_threads(options_.tick_threads); !threads) return tl::unexpected("tick_threads: " + threads.error());
  if (auto threads = check_io_threads(options_.io_threads); !threads) return tl::unexpected("io_threads: " + threads.error());
  auto tcp = listener_.open(options_.bind, options_.port);
  if (!tcp) return tcp;
  if (options_.udp_port) {
    auto udp = udp_.open(options_.bind, *options_.udp_port);
    if (!udp) return tl::unexpected(udp.error());
    control_.set_udp(&udp_);
    udp_.set_impairment(options_.udp_impairment);
  }
  if (!options_.http_port) return tcp;
  auto http = http_listener_.open(options_.bind, *options_.http_port);
  if (!http) return tl::unexpected(fmt::format("HTTP port {}: {}", *options_.http_port, http.error()));
  http_port_ = *http;
  if (!options_.web_root.empty()) warnings_ = http_content_.files.scan(options_.web_root);
  return tcp;
}

tl::expected<void, std::string> ServerApp::open_vmc() {
  if (auto out = vmc_.open(options_.vmc_out, options_.vmc_rate_divisor); !out) return out;
  return vmc_in_.open(options_.vmc_in, options_.bind);
}

void ServerApp::run() {
  if (options_.handle_signals) {
    signals_.async_wait([this](const boost::system::error_code& ec, int) {
      if (!ec) request_stop();
    });
  }
  listener_.start();
  if (options_.http_port) http_listener_.start();
  vmc_in_.start();
  udp_.start();
  registry_.start_writers();
  tick_.start();
  wait_for_ticks();
  if (options_.stats_interval_s > 0) print_stats();
  io_.run();
  tick_.stop();
  registry_.stop_writers();  // no fan-out runs once io_.run() has returned
}

void ServerApp::wait_for_ticks() {
  tick_events_.async_wait(asio::posix::stream_descriptor::wait_read, [this](const boost::system::error_code& ec) {
    if (ec || stopping_) return;
    notifier_.drain();
    nats_relay_.on_wake();
    registry_.fan_out();
    vmc_.on_fanout();  // reads the frames the fan-out took (io_latest)
    udp_.on_fanout();
    nats_publisher_.on_fanout();
    scene_editor_.collect();  // what the tick has passed since a scene change
    wait_for_ticks();
  });
}

void ServerApp::print_stats() {
  stats_timer_.expires_after(std::chrono::duration_cast<std::chrono::steady_clock::duration>(
      std::chrono::duration<double>(options_.stats_interval_s)));
  stats_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (ec || stopping_) return;
    // The same fields as the `stats` reply (PROTOCOL.md §7), so a collector
    // reads one schema whichever way it gets them.
    nlohmann::json fields = control_.stats_json();
    fields.erase("type");
    log_event(LogLevel::kInfo, "stats", fields);
    print_stats();
  });
}

void ServerApp::request_stop() {
  asio::post(io_, [this] {
    if (stopping_) return;
    stopping_ = true;
    listener_.close();
    http_listener_.close();
    http_.close_all();
    vmc_.close();
    vmc_in_.close();
    udp_.close();
    tick_.stop();
    nats_relay_.close();
    nats_publisher_.close();
    boost::system::error_code ignored;
    signals_.cancel(ignored);
    stats_timer_.cancel();
    tick_events_.cancel(ignored);
    // Once every session has flushed and closed, nothing is left to run and
    // io_.run() returns; stalled peers never drain, so the whole stop also has
    // a hard deadline.
    registry_.close_all([this] { stop_deadline_.cancel(); });
    stop_deadline_.expires_after(options_.session.flush_timeout + std::chrono::milliseconds(200));
    stop_deadline_.async_wait([this](const boost::system::error_code& ec) {
      if (!ec) io_.stop();
    });
  });
}

}  // namespace posecast::server
