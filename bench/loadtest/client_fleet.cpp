#include "bench/loadtest/client_fleet.h"

#include <sys/resource.h>

#include <algorithm>
#include <cmath>
#include <chrono>
#include <cstring>
#include <memory>
#include <vector>

#include <boost/asio/connect.hpp>
#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/steady_timer.hpp>
#include <boost/asio/write.hpp>

#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "proto/pose_frame.h"
#include "server/histogram.h"

namespace posecast::loadtest {

namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;

namespace {

struct Shared {
  Clock::time_point measure_start, measure_end;
  double period_us = 0;
  server::Histogram jitter_us;
  uint64_t gaps = 0, errors = 0, bytes = 0;
  int hz = 0;
};

class FleetClient : public std::enable_shared_from_this<FleetClient> {
 public:
  FleetClient(asio::io_context& io, Shared& shared, std::vector<uint32_t> avatars, bool all)
      : socket_(io), shared_(shared), buffer_(64 * 1024), all_(all) {
    for (uint32_t a : avatars) tracks_.push_back({a});
  }

  void start(const asio::ip::tcp::resolver::results_type& endpoints, const std::string& encoding) {
    encoding_ = encoding;
    asio::async_connect(socket_, endpoints, [self = shared_from_this()](const boost::system::error_code& ec, const auto&) {
      if (ec) return self->fail();
      boost::system::error_code ignored;
      self->socket_.set_option(asio::ip::tcp::no_delay(true), ignored);
      self->send_hello_and_subscribe();
      self->read();
    });
  }

  uint64_t frames() const { return frames_; }
  std::size_t subscribed() const { return tracks_.size(); }
  bool ok() const { return !failed_; }

 private:
  struct Track {
    uint32_t avatar;
    uint32_t last_seq = 0;
    bool has_last = false;
    Clock::time_point last_arrival{};
  };

  void fail() {
    if (!failed_) ++shared_.errors;
    failed_ = true;
  }

  void send_hello_and_subscribe() {
    out_.resize(256);
    std::size_t n = *proto::encode(proto::Hello{1, 1, "loadtest"}, out_);
    proto::ControlRequest sub;
    sub.type = proto::RequestType::kSubscribe;
    sub.avatars.all = all_;
    if (!all_)
      for (const Track& t : tracks_) sub.avatars.names.push_back(std::to_string(t.avatar));
    proto::parse_encoding(encoding_, sub.encoding);
    sub.space = sub.encoding == proto::Encoding::kMat43F32 ? proto::Space::kPalette : proto::Space::kLocal;
    const std::string text = proto::to_json_text(sub);
    out_.resize(n + proto::kHeaderBytes + text.size());
    n += *proto::encode_control(text, std::span(out_).subspan(n));
    asio::async_write(socket_, asio::buffer(out_.data(), n), [self = shared_from_this()](const boost::system::error_code& ec, std::size_t) {
      if (ec) self->fail();
    });
  }

  void read() {
    socket_.async_read_some(asio::buffer(buffer_.data() + filled_, buffer_.size() - filled_),
                            [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
                              if (ec) return self->fail();
                              self->filled_ += n;
                              const auto now = Clock::now();
                              if (now >= self->shared_.measure_start && now < self->shared_.measure_end) self->shared_.bytes += n;
                              self->parse(now);
                              self->read();
                            });
  }

  void parse(Clock::time_point now) {
    std::size_t pos = 0;
    const bool measuring = now >= shared_.measure_start && now < shared_.measure_end;
    while (filled_ - pos >= proto::kHeaderBytes) {
      auto h = proto::read_header(std::span(buffer_).subspan(pos, proto::kHeaderBytes));
      if (!h) return fail();
      if (h->body_length + proto::kHeaderBytes > buffer_.size()) buffer_.resize(h->body_length + proto::kHeaderBytes);
      if (filled_ - pos < proto::kHeaderBytes + h->body_length) break;
      if (h->type == proto::MessageType::kPose) {
        auto ph = proto::decode_pose_header(std::span(buffer_).subspan(pos + proto::kHeaderBytes, h->body_length));
        if (!ph) return fail();
        on_frame(*ph, now, measuring);
      } else if (h->type == proto::MessageType::kControl) {
        const auto text = proto::control_text(std::span(buffer_).subspan(pos + proto::kHeaderBytes, h->body_length));
        if (text.find("\"error\"") != std::string_view::npos) fail();
      }
      pos += proto::kHeaderBytes + h->body_length;
    }
    std::memmove(buffer_.data(), buffer_.data() + pos, filled_ - pos);
    filled_ -= pos;
  }

  void on_frame(const proto::PoseHeader& h, Clock::time_point now, bool measuring) {
    // Subscribed to all: avatar ids index the tracks directly.
    Track* t = all_ ? (h.avatar_id < tracks_.size() ? &tracks_[h.avatar_id] : nullptr) : nullptr;
    for (std::size_t i = 0; !all_ && i < tracks_.size(); ++i)
      if (tracks_[i].avatar == h.avatar_id) t = &tracks_[i];
    if (!t) return;
    if (measuring) {
      ++frames_;
      if (t->has_last) {
        const int64_t step = proto::sequence_delta(h.sequence, t->last_seq);
        if (step > 1) shared_.gaps += uint64_t(step - 1);
        const double dt = std::chrono::duration<double, std::micro>(now - t->last_arrival).count();
        shared_.jitter_us.add(uint64_t(std::fabs(dt - shared_.period_us)));
      }
    }
    t->last_seq = h.sequence;
    t->last_arrival = now;
    t->has_last = true;
  }

  asio::ip::tcp::socket socket_;
  Shared& shared_;
  std::vector<std::byte> buffer_, out_;
  std::size_t filled_ = 0;
  std::vector<Track> tracks_;
  std::string encoding_;
  uint64_t frames_ = 0;
  bool all_;
  bool failed_ = false;
};

double cpu_seconds() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  return double(u.ru_utime.tv_sec + u.ru_stime.tv_sec) + double(u.ru_utime.tv_usec + u.ru_stime.tv_usec) / 1e6;
}

}  // namespace

nlohmann::json run_fleet(const FleetOptions& o) {
  asio::io_context io;
  Shared shared;
  asio::ip::tcp::resolver resolver(io);
  const auto endpoints = resolver.resolve(o.host, std::to_string(o.port));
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
    clients.push_back(std::make_shared<FleetClient>(io, shared, std::move(avatars), o.per_client == 0 || per == o.avatars));
    clients.back()->start(endpoints, o.encoding);
  }
  asio::steady_timer end(io);
  end.expires_at(shared.measure_end);
  end.async_wait([&](const boost::system::error_code&) { io.stop(); });
  const double cpu0 = cpu_seconds();
  io.run();
  const double cpu = cpu_seconds() - cpu0;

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
