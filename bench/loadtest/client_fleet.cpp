#include "bench/loadtest/client_fleet.h"

#include <algorithm>
#include <array>
#include <cmath>
#include <chrono>
#include <cstring>
#include <memory>
#include <vector>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/ip/udp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/websocket.hpp>
#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "bench/loadtest/cpu_usage.h"
#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "proto/pose_frame.h"
#include "proto/skeleton_message.h"
#include "proto/udp_receiver.h"
#include "server/histogram.h"

namespace posecast::loadtest {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace websocket = beast::websocket;
using Clock = std::chrono::steady_clock;

namespace {

struct Shared {
  Clock::time_point measure_start, measure_end;
  double period_us = 0;
  server::Histogram jitter_us;
  uint64_t gaps = 0, errors = 0, bytes = 0;
  int hz = 0;
};

// What every fleet client counts, whatever its transport: frames per
// avatar in the window, sequence gaps, arrival jitter.
class FleetClient {
 public:
  FleetClient(Shared& shared, std::vector<uint32_t> avatars, bool all, std::string encoding, bool udp = false)
      : shared_(shared), all_(all), udp_(udp), encoding_(std::move(encoding)) {
    for (uint32_t a : avatars) tracks_.push_back({a});
  }
  virtual ~FleetClient() = default;
  virtual void start(const asio::ip::tcp::resolver::results_type& endpoints) = 0;

  uint64_t frames() const { return frames_; }
  std::size_t subscribed() const { return tracks_.size(); }
  bool ok() const { return !failed_; }

 protected:
  void fail() {
    if (!failed_) ++shared_.errors;
    failed_ = true;
  }

  // HELLO, then the subscribe request: the two messages a client sends.
  std::array<std::vector<std::byte>, 2> hello_and_subscribe() const {
    std::vector<std::byte> hello(256);
    hello.resize(*proto::encode(proto::Hello{1, 1, "loadtest"}, hello));
    proto::ControlRequest sub;
    sub.type = proto::RequestType::kSubscribe;
    sub.avatars.all = all_;
    if (!all_)
      for (const Track& t : tracks_) sub.avatars.names.push_back(std::to_string(t.avatar));
    proto::parse_encoding(encoding_, sub.encoding);
    sub.space = sub.encoding == proto::Encoding::kMat43F32 ? proto::Space::kPalette : proto::Space::kLocal;
    sub.udp = udp_;
    const std::string text = proto::to_json_text(sub);
    std::vector<std::byte> control(proto::kHeaderBytes + text.size());
    control.resize(*proto::encode_control(text, control));
    return {std::move(hello), std::move(control)};
  }

  // One whole message as received.
  void on_message(const proto::MessageHeader& h, std::span<const std::byte> body, Clock::time_point now) {
    if (h.type == proto::MessageType::kPose) {
      auto ph = proto::decode_pose_header(body);
      if (!ph) return fail();
      on_frame(ph->avatar_id, ph->sequence, now);
    } else if (h.type == proto::MessageType::kControl) {
      if (proto::control_text(body).find("\"error\"") != std::string_view::npos) fail();
      else on_control(proto::control_text(body));
    } else if (h.type == proto::MessageType::kSkeleton) {
      on_skeleton(body);
    }
  }
  // UDP subscriptions: the subscribed reply (port, token) and the SKELETONs
  // that size the receiver.
  virtual void on_control(std::string_view) {}
  virtual void on_skeleton(std::span<const std::byte>) {}

  // A frame of `avatar`, however it came.
  void on_frame(uint32_t avatar, uint32_t sequence, Clock::time_point now) {
    const bool measuring = now >= shared_.measure_start && now < shared_.measure_end;
    // Subscribed to all: avatar ids index the tracks directly.
    Track* t = all_ ? (avatar < tracks_.size() ? &tracks_[avatar] : nullptr) : nullptr;
    for (std::size_t i = 0; !all_ && i < tracks_.size(); ++i)
      if (tracks_[i].avatar == avatar) t = &tracks_[i];
    if (!t) return;
    if (measuring) {
      ++frames_;
      if (t->has_last) {
        const int64_t step = proto::sequence_delta(sequence, t->last_seq);
        if (step > 1) shared_.gaps += uint64_t(step - 1);
        const double dt = std::chrono::duration<double, std::micro>(now - t->last_arrival).count();
        shared_.jitter_us.add(uint64_t(std::fabs(dt - shared_.period_us)));
      }
    }
    t->last_seq = sequence;
    t->last_arrival = now;
    t->has_last = true;
  }

  void count_bytes(std::size_t n, Clock::time_point now) {
    if (now >= shared_.measure_start && now < shared_.measure_end) shared_.bytes += n;
  }

 private:
  struct Track {
    uint32_t avatar;
    uint32_t last_seq = 0;
    bool has_last = false;
    Clock::time_point last_arrival{};
  };

  Shared& shared_;
  std::vector<Track> tracks_;
  bool all_, udp_;
  std::string encoding_;
  uint64_t frames_ = 0;
  bool failed_ = false;
};

// Over raw TCP: splits the byte stream into messages. With `udp` the
// subscription asks for datagrams (PROTOCOL.md §12): the frames then come on
// a UDP socket, decoded by proto::UdpReceiver and acknowledged as a real
// client does (as frames complete, at most every kAckInterval; before the
// first, every kHelloInterval), so that the server codes deltas.
class TcpFleetClient final : public FleetClient, public std::enable_shared_from_this<TcpFleetClient> {
 public:
  TcpFleetClient(asio::io_context& io, Shared& shared, std::vector<uint32_t> avatars, bool all, std::string encoding,
                 bool udp)
      : FleetClient(shared, std::move(avatars), all, std::move(encoding), udp), socket_(io), buffer_(64 * 1024),
        udp_socket_(io), hello_timer_(io) {}

  void start(const asio::ip::tcp::resolver::results_type& endpoints) override {
    asio::async_connect(socket_, endpoints, [self = shared_from_this()](const boost::system::error_code& ec, const auto&) {
      if (ec) return self->fail();
      boost::system::error_code ignored;
      self->socket_.set_option(asio::ip::tcp::no_delay(true), ignored);
      auto [hello, control] = self->hello_and_subscribe();
      self->out_ = std::move(hello);
      self->out_.insert(self->out_.end(), control.begin(), control.end());
      asio::async_write(self->socket_, asio::buffer(self->out_),
                        [self](const boost::system::error_code& e, std::size_t) {
                          if (e) self->fail();
                        });
      self->read();
    });
  }

 private:
  void read() {
    socket_.async_read_some(asio::buffer(buffer_.data() + filled_, buffer_.size() - filled_),
                            [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
                              if (ec) return self->fail();
                              self->filled_ += n;
                              const auto now = Clock::now();
                              self->count_bytes(n, now);
                              self->parse(now);
                              self->read();
                            });
  }

  void parse(Clock::time_point now) {
    std::size_t pos = 0;
    while (filled_ - pos >= proto::kHeaderBytes) {
      auto h = proto::read_header(std::span(buffer_).subspan(pos, proto::kHeaderBytes));
      if (!h) return fail();
      if (h->body_length + proto::kHeaderBytes > buffer_.size()) buffer_.resize(h->body_length + proto::kHeaderBytes);
      if (filled_ - pos < proto::kHeaderBytes + h->body_length) break;
      on_message(*h, std::span(buffer_).subspan(pos + proto::kHeaderBytes, h->body_length), now);
      pos += proto::kHeaderBytes + h->body_length;
    }
    std::memmove(buffer_.data(), buffer_.data() + pos, filled_ - pos);
    filled_ -= pos;
  }

  static constexpr std::chrono::milliseconds kAckInterval{10}, kHelloInterval{100};
  static constexpr int kReceiveBufferBytes = 4 << 20;

  void on_control(std::string_view text) override {
    const auto j = nlohmann::json::parse(text, nullptr, false);
    if (!j.is_object() || j.value("type", "") != "subscribed" || !j.contains("udp")) return;
    const auto& u = j["udp"];
    if (!u.is_object() || !u["port"].is_number_unsigned() || !u["token"].is_string()) return fail();
    const std::string token = u["token"].get<std::string>();
    boost::system::error_code ec;
    const auto server = socket_.remote_endpoint(ec);
    if (ec || token.size() != 16) return fail();
    receiver_ = std::make_unique<proto::UdpReceiver>(std::stoull(token, nullptr, 16));
    server_ = asio::ip::udp::endpoint(server.address(), uint16_t(u["port"].get<uint64_t>()));
    udp_socket_.open(server_.protocol(), ec);
    if (ec) return fail();
    // A client of every avatar takes a tick's datagrams in one burst (1,000
    // at 1,000 avatars): the default 208 KiB buffer holds about 200 of them.
    udp_socket_.set_option(asio::socket_base::receive_buffer_size(kReceiveBufferBytes), ec);  // capped by rmem_max
    udp_rx_.resize(proto::kMaxDatagramBytes + 1);
    receive_datagram();
    hello();
  }

  void on_skeleton(std::span<const std::byte> body) override {
    proto::SkeletonMessage sk;
    if (!receiver_ || !proto::decode(body, sk)) return;
    receiver_->add_avatar(sk.avatar_id, proto::PoseLayout::from(sk));
  }

  void hello() {
    if (!any_frame_) send_ack();
    hello_timer_.expires_after(kHelloInterval);
    hello_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
      if (!ec) self->hello();
    });
  }

  void send_ack() {
    if (ack_in_flight_) return;
    const std::size_t n = proto::encode(receiver_->make_ack(), ack_).value_or(0);
    ack_in_flight_ = true;
    last_ack_ = Clock::now();
    udp_socket_.async_send_to(asio::buffer(ack_.data(), n), server_,
                              [self = shared_from_this()](const boost::system::error_code&, std::size_t) {
                                self->ack_in_flight_ = false;  // a lost ack is one more keyframe
                              });
  }

  void receive_datagram() {
    udp_socket_.async_receive_from(asio::buffer(udp_rx_), udp_from_,
                                   [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
                                     if (ec == asio::error::operation_aborted) return;
                                     if (!ec) self->on_datagram(n);
                                     self->receive_datagram();
                                   });
  }

  void on_datagram(std::size_t n) {
    const auto now = Clock::now();
    count_bytes(n, now);
    const auto r = receiver_->receive(std::span(udp_rx_.data(), n));
    if (r.outcome == proto::UdpReceiver::Outcome::kMalformed || r.outcome == proto::UdpReceiver::Outcome::kWrongToken)
      return fail();
    if (r.outcome != proto::UdpReceiver::Outcome::kFrame) return;
    any_frame_ = true;
    on_frame(r.header.avatar_id, r.header.sequence, now);
    if (now - last_ack_ >= kAckInterval) send_ack();
  }

  asio::ip::tcp::socket socket_;
  std::vector<std::byte> buffer_, out_;
  std::size_t filled_ = 0;
  // UDP subscriptions only.
  asio::ip::udp::socket udp_socket_;
  asio::ip::udp::endpoint server_, udp_from_;
  asio::steady_timer hello_timer_;
  std::unique_ptr<proto::UdpReceiver> receiver_;
  std::vector<std::byte> udp_rx_;
  std::array<std::byte, proto::kMaxDatagramBytes> ack_{};
  bool ack_in_flight_ = false, any_frame_ = false;
  Clock::time_point last_ack_{};
};

// Over WebSocket (/stream on the HTTP port): one protocol message per
// binary WebSocket message.
class WsFleetClient final : public FleetClient, public std::enable_shared_from_this<WsFleetClient> {
 public:
  WsFleetClient(asio::io_context& io, Shared& shared, std::vector<uint32_t> avatars, bool all, std::string encoding)
      : FleetClient(shared, std::move(avatars), all, std::move(encoding)), ws_(io) {}

  void start(const asio::ip::tcp::resolver::results_type& endpoints) override {
    asio::async_connect(ws_.next_layer(), endpoints, [self = shared_from_this()](const boost::system::error_code& ec,
                                                                                 const asio::ip::tcp::endpoint& ep) {
      if (ec) return self->fail();
      boost::system::error_code ignored;
      self->ws_.next_layer().set_option(asio::ip::tcp::no_delay(true), ignored);
      self->ws_.binary(true);
      self->ws_.async_handshake(fmt::format("{}:{}", ep.address().to_string(), ep.port()), "/stream",
                                [self](const boost::system::error_code& e) {
                                  if (e) return self->fail();
                                  self->out_ = self->hello_and_subscribe();
                                  self->send(0);
                                  self->read();
                                });
    });
  }

 private:
  void send(std::size_t i) {
    if (i == out_.size()) return;
    ws_.async_write(asio::buffer(out_[i]), [self = shared_from_this(), i](const boost::system::error_code& ec, std::size_t) {
      if (ec) return self->fail();
      self->send(i + 1);
    });
  }

  void read() {
    buffer_.clear();
    ws_.async_read(buffer_, [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
      if (ec) return self->fail();
      const auto now = Clock::now();
      self->count_bytes(n, now);
      const auto data = self->buffer_.cdata();
      auto split = proto::split_message({static_cast<const std::byte*>(data.data()), data.size()});
      if (!split || split->total != data.size()) return self->fail();
      self->on_message(split->header, split->body, now);
      self->read();
    });
  }

  websocket::stream<asio::ip::tcp::socket> ws_;
  beast::flat_buffer buffer_;
  std::array<std::vector<std::byte>, 2> out_;
};

}  // namespace

nlohmann::json run_fleet(const FleetOptions& o) {
  asio::io_context io;
  Shared shared;
  asio::ip::tcp::resolver resolver(io);
  const auto endpoints = resolver.resolve(o.host, std::to_string(o.port));
  const auto ws_endpoints = o.ws_port ? resolver.resolve(o.host, std::to_string(o.ws_port)) : endpoints;
  // The tick rate from one handshake, before the fleet starts.
  {
    asio::ip::tcp::socket s(io);
    asio::connect(s, endpoints);
    std::vector<std::byte> hello(64);
    asio::write(s, asio::buffer(hello.data(), *proto::encode(proto::Hello{1, 1, "loadtest-probe"}, hello)));
    std::array<std::byte, proto::kHeaderBytes> hdr;
    asio::read(s, asio::buffer(hdr));
    auto h = proto::read_header(hdr);
    std::vector<std::byte> body(h ? h->body_length : 0);
    asio::read(s, asio::buffer(body));
    proto::Welcome w;
    shared.hz = h && proto::decode(body, w) ? w.tick_hz : 30;
  }
  shared.period_us = 1e6 / shared.hz;
  const auto start = Clock::now();
  shared.measure_start = start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(o.warmup_s));
  shared.measure_end = shared.measure_start + std::chrono::duration_cast<Clock::duration>(std::chrono::duration<double>(o.seconds));
  std::vector<std::shared_ptr<FleetClient>> clients;
  const int per = o.per_client > 0 ? std::min(o.per_client, o.avatars) : o.avatars;
  for (int c = 0; c < o.clients; ++c) {
    std::vector<uint32_t> avatars;
    for (int k = 0; k < per; ++k) avatars.push_back(uint32_t((c * per + k) % std::max(o.avatars, 1)));
    const bool all = o.per_client == 0 || per == o.avatars;
    if (o.ws_port) clients.push_back(std::make_shared<WsFleetClient>(io, shared, std::move(avatars), all, o.encoding));
    else clients.push_back(std::make_shared<TcpFleetClient>(io, shared, std::move(avatars), all, o.encoding, o.udp));
    clients.back()->start(o.ws_port ? ws_endpoints : endpoints);
  }
  // The clients read on for a while after the window: the load test reads
  // the server's stats just after it, and must see every client connected
  // and reading, not the fleet's teardown (drops counted as clients stop).
  constexpr std::chrono::seconds kReadOnAfterWindow{2};
  const double cpu0 = process_cpu().seconds;
  double cpu = 0;
  asio::steady_timer window_end(io), end(io);
  window_end.expires_at(shared.measure_end);
  window_end.async_wait([&](const boost::system::error_code&) { cpu = process_cpu().seconds - cpu0; });
  end.expires_at(shared.measure_end + kReadOnAfterWindow);
  end.async_wait([&](const boost::system::error_code&) { io.stop(); });
  io.run();

  uint64_t frames = 0, expected = 0, connected = 0;
  double min_ratio = 1e9, sum_ratio = 0;
  for (const auto& c : clients) {
    const uint64_t exp = uint64_t(double(c->subscribed()) * shared.hz * o.seconds);
    const double ratio = exp ? double(c->frames()) / double(exp) : 0;
    frames += c->frames();
    expected += exp;
    connected += c->ok();
    min_ratio = std::min(min_ratio, ratio);
    sum_ratio += ratio;
  }
  return {{"clients", o.clients},
          {"connected", connected},
          {"frames", frames},
          {"expected", expected},
          {"min_client_ratio", clients.empty() ? 0 : min_ratio},
          {"mean_client_ratio", clients.empty() ? 0 : sum_ratio / double(clients.size())},
          {"gaps", shared.gaps},
          {"arrival_jitter_us_p50", shared.jitter_us.percentile(0.5)},
          {"arrival_jitter_us_p99", shared.jitter_us.percentile(0.99)},
          {"arrival_jitter_us_max", shared.jitter_us.max()},
          {"bytes", shared.bytes},
          {"errors", shared.errors},
          {"cpu_s", cpu},
          {"seconds", o.seconds}};
}

}  // namespace posecast::loadtest
