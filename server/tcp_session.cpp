#include "server/tcp_session.h"

#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <fmt/format.h>

#include "server/session_registry.h"

namespace posecast::server {

namespace asio = boost::asio;

struct TcpSession::Remote {
  asio::ip::address address;
  std::string name;
};

TcpSession::Remote TcpSession::remote_of(const asio::ip::tcp::socket& socket) {
  boost::system::error_code ec;
  const auto ep = socket.remote_endpoint(ec);
  if (ec) return {{}, "?"};
  return {ep.address(), fmt::format("{}:{}", ep.address().to_string(), ep.port())};
}

TcpSession::TcpSession(asio::ip::tcp::socket socket, SessionRegistry& registry, ControlHandler& control,
                       const SessionConfig& config)
    : TcpSession(std::move(socket), remote_of(socket), registry, control, config) {}

TcpSession::TcpSession(asio::ip::tcp::socket&& socket, Remote remote, SessionRegistry& registry, ControlHandler& control,
                       const SessionConfig& config)
    : Session(Transport::kTcp, socket.get_executor(), remote.address, std::move(remote.name), registry, control, config),
      socket_(std::move(socket)) {
  boost::system::error_code ec;
  socket_.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  socket_.set_option(asio::socket_base::send_buffer_size(kSendBufferBytes), ec);
  socket_.non_blocking(true, ec);  // write_fanout_batch's writes; the async operations are unaffected
}

void TcpSession::read_message() {
  asio::async_read(socket_, asio::buffer(header_), [self = self()](const boost::system::error_code& ec, std::size_t) {
    if (self->closed()) return;
    if (ec) return self->close(ec == asio::error::eof ? "peer closed" : ec.message());
    // Clients send HELLO and CONTROL only: the body limit is the control limit,
    // checked before anything is allocated.
    auto h = proto::read_header(self->header_, proto::kMaxControlBytes);
    if (!h) return self->reject("protocol_error", fmt::format("bad message header: {}", proto::to_string(h.error())));
    self->read_body(h->body_length, h->type);
  });
}

void TcpSession::read_body(std::size_t length, proto::MessageType type) {
  const std::size_t before = body_.capacity();
  body_.resize(length);
  if (body_.capacity() > before && !subscriptions().account().charge(body_.capacity() - before))
    return close("over the client memory budget (read buffer)");
  asio::async_read(socket_, asio::buffer(body_), [self = self(), type](const boost::system::error_code& ec, std::size_t) {
    if (self->closed()) return;
    if (ec) return self->close(ec == asio::error::eof ? "peer closed" : ec.message());
    self->on_message(type, self->body_);
  });
}

void TcpSession::write_gathered() { write_rest(gather(), 0); }

// A fan-out's batch goes out first through non-blocking gathered writes (one
// sendmsg, unless it has more buffers than Asio passes to one): a batch that
// fits the socket's send buffer, which is nearly every one, is done here,
// with no write operation, no handler allocation and no round trip through
// the scheduler (BENCHMARKS.md, "The fan-out against a bare epoll + writev
// server"). What does not fit, and every other batch, goes through
// async_write, which keeps replies sent from one handler in one batch: they
// queue while it is in flight.
void TcpSession::write_fanout_batch() {
  std::span<const asio::const_buffer> rest = gather();
  std::size_t written = 0;
  boost::system::error_code ec;
  while (!rest.empty()) {
    const std::size_t n = socket_.write_some(rest, ec);
    if (ec == asio::error::would_block || ec == asio::error::try_again || (!ec && n == 0)) {
      ec.clear();
      break;
    }
    if (ec) break;
    written += n;
    rest = unsent(rest, n);
  }
  fanout_rest_ = rest, fanout_written_ = written, fanout_error_ = ec;
}

void TcpSession::finish_fanout_write() {
  if (fanout_error_ || fanout_rest_.empty()) return on_write(fanout_error_, fanout_written_);
  write_rest(fanout_rest_, fanout_written_);
}

void TcpSession::write_rest(std::span<const asio::const_buffer> rest, std::size_t written) {
  // A span, not the vector: the write operation copies its buffer sequence,
  // and copying a vector would allocate on every write.
  asio::async_write(socket_, rest, [self = self(), written](const boost::system::error_code& ec, std::size_t n) {
    self->on_write(ec, written + n);
  });
}

void TcpSession::shutdown_transport() {
  boost::system::error_code ignored;
  socket_.shutdown(asio::ip::tcp::socket::shutdown_both, ignored);
  socket_.close(ignored);
}

}  // namespace posecast::server
