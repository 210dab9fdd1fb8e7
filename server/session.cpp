#include "server/session.h"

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
    : Peer(registry.memory_budget(), config.limits, registry.stats()),
      socket_(std::move(socket)),
      registry_(registry),
      control_(control),
      config_(config),
      read_deadline_(socket_.get_executor()),
      flush_timer_(socket_.get_executor()) {
  boost::system::error_code ec;
  const auto ep = socket_.remote_endpoint(ec);
  if (!ec) address_ = ep.address();
  peer_ = ec ? "?" : fmt::format("{}:{}", ep.address().to_string(), ep.port());
  socket_.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  socket_.set_option(asio::socket_base::send_buffer_size(kSendBufferBytes), ec);
}

void Session::start() {
  arm_read_deadline(config_.handshake_timeout);
  read_header();
}

void Session::arm_read_deadline(std::chrono::milliseconds timeout) {
  if (timeout.count() <= 0) {
    read_deadline_.cancel();
    return;
  }
  read_deadline_.expires_after(timeout);
  read_deadline_.async_wait([self = shared_from_this(), timeout](const boost::system::error_code& ec) {
    if (ec || self->closed_ || self->closing_) return;
    if (!self->welcomed_) return self->reject("bad_hello", "no HELLO within the handshake timeout");
    if (self->subscriptions().subscription_count() > 0) return self->arm_read_deadline(timeout);
    self->reject("idle", fmt::format("no subscription and nothing received for {} s", timeout.count() / 1000.0));
  });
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
  const std::size_t before = body_.capacity();
  body_.resize(length);
  if (body_.capacity() > before && !subscriptions().account().charge(body_.capacity() - before))
    return close("over the client memory budget (read buffer)");
  asio::async_read(socket_, asio::buffer(body_), [self = shared_from_this(), type](const boost::system::error_code& ec, std::size_t) {
    if (self->closed_) return;
    if (ec) return self->close(ec == asio::error::eof ? "peer closed" : ec.message());
    self->handle_message(type);
    if (self->closing_ || self->closed_) return;
    self->arm_read_deadline(self->config_.idle_timeout);
    self->read_header();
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
    set_client_name(std::move(hello.client_name));
    registry_.log_connect(*this);
    send_bytes(control_.welcome_message());
    return;
  }
  if (type != proto::MessageType::kControl)
    return reject("protocol_error", fmt::format("unexpected message type {} from a client", int(type)));
  control_.handle(*this, proto::control_text(body_));
}

void Session::on_fanout(Clock::time_point now) {
  if (closed_ || closing_) return;
  SubscriptionSet& subs = subscriptions();
  subs.offer_frames();
  if (auto why = subs.slow_verdict(now)) return close(*why);
  start_write();
}

void Session::start_write() {
  if (closed_) return;
  SubscriptionSet& subs = subscriptions();
  if (subs.writing()) return;
  // Only here, with no write in flight, may the gather array grow: the write
  // in flight holds a span over it. Steady state never grows it.
  const std::size_t before = gather_.capacity();
  gather_.clear();
  gather_.reserve(subs.queued_messages() + subs.subscription_count());
  if (gather_.capacity() > before &&
      !subs.account().charge((gather_.capacity() - before) * sizeof(asio::const_buffer)))
    return close("over the client memory budget (write buffers)");
  const std::size_t buffers = subs.take_batch([this](std::span<const std::byte> b) {
    gather_.push_back(asio::buffer(b.data(), b.size()));
  });
  if (buffers == 0) {
    if (closing_) close("closed after flush");
    return;
  }
  // One gathered write per session per tick (CONVENTIONS.md 12). A span, not
  // the vector: the write operation copies its buffer sequence, and copying
  // a vector would allocate on every write.
  asio::async_write(socket_, std::span<const asio::const_buffer>(gather_),
                    [self = shared_from_this()](const boost::system::error_code& ec, std::size_t n) {
    self->on_write(ec, n);
  });
}

void Session::on_write(const boost::system::error_code& ec, std::size_t bytes) {
  subscriptions().write_done();
  registry_.stats().bytes_sent.fetch_add(bytes, std::memory_order_relaxed);
  if (closed_) return;
  if (ec) return close(ec.message());
  start_write();
}

void Session::close_after_flush(std::string_view reason) {
  if (closed_ || closing_) return;
  closing_ = true;
  registry_.log_disconnect(*this, reason);
  read_deadline_.cancel();
  flush_timer_.expires_after(config_.flush_timeout);
  flush_timer_.async_wait([self = shared_from_this()](const boost::system::error_code& ec) {
    if (!ec) self->close("flush timed out");
  });
  start_write();
}

void Session::close(std::string_view reason) {
  if (closed_) return;
  if (!closing_) registry_.log_disconnect(*this, reason);
  closed_ = true;
  subscriptions().release_all();
  boost::system::error_code ignored;
  read_deadline_.cancel();
  flush_timer_.cancel();
  socket_.shutdown(asio::ip::tcp::socket::shutdown_both, ignored);
  socket_.close(ignored);
  registry_.remove_later();
}

}  // namespace posecast::server
