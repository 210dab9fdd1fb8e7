#include "server/session.h"

#include <cstring>

#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <fmt/format.h>

#include "proto/framing.h"
#include "proto/handshake.h"
#include "server/control_handler.h"
#include "server/session_registry.h"

namespace posecast::server {

namespace asio = boost::asio;

Session::Session(asio::ip::tcp::socket socket, SessionRegistry& registry, ControlHandler& control,
                 const SessionConfig& config)
    : socket_(std::move(socket)),
      registry_(registry),
      control_(control),
      config_(config),
      handshake_timer_(socket_.get_executor()),
      flush_timer_(socket_.get_executor()) {
  boost::system::error_code ec;
  const auto ep = socket_.remote_endpoint(ec);
  peer_ = ec ? "?" : fmt::format("{}:{}", ep.address().to_string(), ep.port());
  socket_.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  socket_.set_option(asio::socket_base::send_buffer_size(kSendBufferBytes), ec);
}

void Session::start() {
  handshake_timer_.expires_after(config_.handshake_timeout);
  handshake_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
    if (!ec && !self->welcomed_) self->reject("bad_hello", "no HELLO within the handshake timeout");
  });
  read_header();
}

void Session::reject(std::string_view code, std::string_view message) {
  send_json(proto::make_error(std::nullopt, code, message));
  close_after_flush(message);
}

void Session::read_header() {
  asio::async_read(socket_, asio::buffer(header_), [self = shared_from_this()](const boost::system::error_code& ec, std::size_t) {
    if (self->closed_) return;
    if (ec) return self->close(ec == asio::error::eof ? "peer closed" : ec.message());
    // Clients send HELLO and CONTROL only: the body limit is the control limit,
    // checked before anything is allocated.
    auto h = proto::read_header(self->header_, proto::kMaxControlBytes);
    if (!h) return self->reject("protocol_error", fmt::format("bad message header: {}", proto::to_string(h.error())));
    self->read_body(h->body_length, h->type);
  });
}

void Session::read_body(std::size_t length, proto::MessageType type) {
  body_.resize(length);
  asio::async_read(socket_, asio::buffer(body_), [self = shared_from_this(), type](const boost::system::error_code& ec, std::size_t) {
    if (self->closed_) return;
    if (ec) return self->close(ec == asio::error::eof ? "peer closed" : ec.message());
    self->handle_message(type);
    if (!self->closing_ && !self->closed_) self->read_header();
  });
}

void Session::handle_message(proto::MessageType type) {
  if (!welcomed_) {
    proto::Hello hello;
    if (type != proto::MessageType::kHello) return reject("bad_hello", "the first message must be HELLO");
    if (auto r = proto::decode(body_, hello); !r)
      return reject("bad_hello", fmt::format("bad HELLO: {}", proto::to_string(r.error())));
    if (!proto::negotiate_version(hello))
      return reject("unsupported_version", fmt::format("server speaks version {}, client {}..{}",
                                                               proto::kProtocolVersion, hello.version_min, hello.version_max));
    welcomed_ = true;
    handshake_timer_.cancel();
    send_bytes(control_.welcome_message());
    return;
  }
  if (type != proto::MessageType::kControl)
    return reject("protocol_error", fmt::format("unexpected message type {} from a client", int(type)));
  control_.handle(*this, proto::control_text(body_));
}

void Session::send_json(const nlohmann::json& j) {
  const std::string text = j.dump();
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::kHeaderBytes + text.size());
  if (!proto::encode_control(text, *bytes)) return;  // only if a reply outgrew 64 KiB: a server bug
  queue_.push_back({std::move(bytes), true});
  if (++queued_replies_ > kMaxQueuedReplies) return close("too many requests: reply queue full");
  if (!write_in_flight_) start_write();
}

void Session::send_bytes(std::shared_ptr<const std::vector<std::byte>> bytes) {
  queue_.push_back({std::move(bytes), false});
  if (!write_in_flight_) start_write();
}

void Session::subscribe(AvatarSim& avatar, StreamKind kind, uint32_t divisor) {
  unsubscribe(avatar.id());
  auto s = std::make_unique<Subscription>();
  s->avatar = &avatar;
  s->kind = kind;
  s->divisor = divisor;
  const std::size_t max_bytes = avatar.max_frame_bytes(kind);
  s->pending.resize(max_bytes);
  s->inflight.resize(max_bytes);
  PoseStream& stream = avatar.stream(kind);
  stream.enable(max_bytes);
  stream.subscribers.fetch_add(1, std::memory_order_relaxed);
  subs_.push_back(std::move(s));
  send_bytes(avatar.skeleton_message());
}

void Session::release_subscription(Subscription& s) {
  if (!s.active) return;
  s.active = false;
  s.avatar->stream(s.kind).subscribers.fetch_sub(1, std::memory_order_relaxed);
}

bool Session::unsubscribe(uint32_t avatar_id) {
  bool found = false;
  for (auto& s : subs_)
    if (s->active && s->avatar->id() == avatar_id) release_subscription(*s), found = true;
  if (!write_in_flight_) std::erase_if(subs_, [](const auto& s) { return !s->active; });
  return found;
}

std::vector<uint32_t> Session::subscribed_ids() const {
  std::vector<uint32_t> ids;
  for (const auto& s : subs_)
    if (s->active) ids.push_back(s->avatar->id());
  return ids;
}

void Session::on_fanout(Clock::time_point now) {
  if (closed_ || closing_) return;
  for (auto& sp : subs_) {
    Subscription& s = *sp;
    if (!s.active) continue;
    const PoseStream::Slot* slot = s.avatar->io_latest[std::size_t(s.kind)];
    if (slot == nullptr || slot->sequence % s.divisor != 0) continue;
    if (s.has_pending) {  // latest wins: the unsent older frame is dropped
      ++window_dropped_;
      registry_.stats().dropped_frames.fetch_add(1, std::memory_order_relaxed);
    }
    std::memcpy(s.pending.data(), slot->bytes.get(), slot->size);
    s.pending_size = slot->size;
    s.has_pending = true;
    ++window_produced_;
  }
  if (write_in_flight_ && now - write_started_ > config_.write_timeout)
    return close(fmt::format("write stalled for more than {} ms", config_.write_timeout.count()));
  if (now - window_start_ >= config_.write_timeout) {
    if (window_produced_ > 0 && window_dropped_ * 2 > window_produced_)
      return close(fmt::format("too slow: dropped {} of {} frames in {} ms", window_dropped_, window_produced_,
                               config_.write_timeout.count()));
    window_start_ = now;
    window_produced_ = window_dropped_ = 0;
  }
  if (!write_in_flight_) start_write();
}

void Session::start_write() {
  if (closed_ || write_in_flight_) return;
  // Only here, with no write in flight, may the gather array grow: the write
  // in flight holds a span over it. Steady state never grows it.
  gather_.clear();
  gather_.reserve(queue_.size() + subs_.size());
  inflight_msgs_.clear();
  while (!queue_.empty()) {
    if (queue_.front().is_reply) --queued_replies_;
    inflight_msgs_.push_back(std::move(queue_.front()));
    queue_.pop_front();
    gather_.push_back(asio::buffer(*inflight_msgs_.back().bytes));
  }
  uint64_t frames = 0;
  for (auto& sp : subs_) {
    Subscription& s = *sp;
    if (!s.active || !s.has_pending) continue;
    std::swap(s.pending, s.inflight);
    s.inflight_size = s.pending_size;
    s.has_pending = false;
    gather_.push_back(asio::buffer(s.inflight.data(), s.inflight_size));
    ++frames;
  }
  if (gather_.empty()) {
    if (closing_) close("closed after flush");
    return;
  }
  write_in_flight_ = true;
  write_started_ = Clock::now();
  registry_.stats().frames_sent.fetch_add(frames, std::memory_order_relaxed);
  // One gathered write per session per tick (CONVENTIONS.md 12). A span, not
  // the vector: the write operation copies its buffer sequence, and copying
  // a vector would allocate on every write.
  asio::async_write(socket_, std::span<const asio::const_buffer>(gather_),
                    [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
    self->on_write(ec, n);
  });
}

void Session::on_write(const boost::system::error_code& ec, std::size_t bytes) {
  write_in_flight_ = false;
  registry_.stats().bytes_sent.fetch_add(bytes, std::memory_order_relaxed);
  if (closed_) return;
  if (ec) return close(ec.message());
  std::erase_if(subs_, [](const auto& s) { return !s->active; });
  start_write();
}

void Session::close_after_flush(std::string_view reason) {
  if (closed_ || closing_) return;
  closing_ = true;
  registry_.log_disconnect(*this, reason);
  flush_timer_.expires_after(config_.flush_timeout);
  flush_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
    if (!ec) self->close("flush timed out");
  });
  if (!write_in_flight_) start_write();
}

void Session::close(std::string_view reason) {
  if (closed_) return;
  if (!closing_) registry_.log_disconnect(*this, reason);
  closed_ = true;
  for (auto& s : subs_) release_subscription(*s);
  boost::system::error_code ignored;
  handshake_timer_.cancel();
  flush_timer_.cancel();
  socket_.shutdown(asio::ip::tcp::socket::shutdown_both, ignored);
  socket_.close(ignored);
  registry_.remove_later();
}

}  // namespace posecast::server
