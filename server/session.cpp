#include "server/session.h"

#include <utility>

#include <fmt/format.h>

#include "proto/handshake.h"
#include "server/control_handler.h"
#include "server/session_registry.h"

namespace posecast::server {

namespace asio = boost::asio;

const char* to_string(Transport t) {
  switch (t) {
    case Transport::kTcp: return "tcp";
    case Transport::kWebSocket: return "ws";
  }
  return "?";
}

Session::Session(Transport transport, const asio::any_io_executor& executor, const asio::ip::address& address,
                 std::string peer, SessionRegistry& registry, ControlHandler& control, const SessionConfig& config)
    : Peer(registry.memory_budget(), config.limits, registry.stats()),
      transport_(transport),
      registry_(registry),
      control_(control),
      config_(config),
      address_(address),
      peer_(std::move(peer)),
      read_deadline_(executor),
      flush_timer_(executor) {}

void Session::start() {
  arm_read_deadline(config_.handshake_timeout);
  read_message();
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

void Session::on_message(proto::MessageType type, std::span<const std::byte> body) {
  if (!welcomed_) {
    proto::Hello hello;
    if (type != proto::MessageType::kHello) return reject("bad_hello", "the first message must be HELLO");
    if (auto r = proto::decode(body, hello); !r)
      return reject("bad_hello", fmt::format("bad HELLO: {}", proto::to_string(r.error())));
    if (!proto::negotiate_version(hello))
      return reject("unsupported_version", fmt::format("server speaks version {}, client {}..{}",
                                                       proto::kProtocolVersion, hello.version_min, hello.version_max));
    welcomed_ = true;
    client_name_ = std::move(hello.client_name);
    registry_.log_connect(*this);
    send_bytes(control_.welcome_message());
  } else if (type != proto::MessageType::kControl) {
    return reject("protocol_error", fmt::format("unexpected message type {} from a client", int(type)));
  } else {
    control_.handle(*this, proto::control_text(body));
  }
  if (closing_ || closed_) return;
  arm_read_deadline(config_.idle_timeout);
  read_message();
}

bool Session::prepare_fanout(Clock::time_point now) {
  if (closed_ || closing_) return false;
  SubscriptionSet& subs = subscriptions();
  subs.offer_frames();
  if (auto why = subs.slow_verdict(now)) return close(*why), false;
  fanout_round_start_ = now;
  start_write();
  fanout_round_start_.reset();
  return std::exchange(fanout_batch_, false);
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
  const std::size_t buffers = subs.take_batch(
      [this](std::span<const std::byte> b) { gather_.push_back(asio::buffer(b.data(), b.size())); }, fanout_round_start_);
  if (buffers == 0) {
    if (closing_) finish_flush();
    return;
  }
  if (fanout_round_start_ && writes_fanout_batch()) {
    fanout_batch_ = true;
    return;
  }
  write_gathered();
}

std::span<const asio::const_buffer> Session::unsent(std::span<const asio::const_buffer> rest, std::size_t written) {
  std::size_t first = std::size_t(rest.data() - gather_.data());
  while (first < gather_.size() && written >= gather_[first].size()) written -= gather_[first++].size();
  if (first < gather_.size()) gather_[first] += written;
  return std::span<const asio::const_buffer>(gather_).subspan(first);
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
  read_deadline_.cancel();
  flush_timer_.cancel();
  shutdown_transport();
  registry_.remove_later();
}

}  // namespace posecast::server
