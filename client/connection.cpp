#include "client/connection.h"

#include <poll.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/write.hpp>
#include <fmt/format.h>

#include "proto/framing.h"

namespace posecast::client {

namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;

namespace {

ClientFail fail(ClientErrorCode code, std::string message) { return ClientFail(ClientError{code, std::move(message)}); }

// A failed receive: the peer's orderly close (and a reset, which is how a
// killed server's kernel answers) are kClosed, anything else kIo.
ClientFail receive_error(const boost::system::error_code& ec) {
  if (ec == asio::error::eof) return fail(ClientErrorCode::kClosed, "server closed the connection");
  if (ec == asio::error::connection_reset) return fail(ClientErrorCode::kClosed, "server reset the connection");
  return fail(ClientErrorCode::kIo, "receive: " + ec.message());
}

}  // namespace

ClientError protocol_error(std::string_view what, proto::ProtoError e) {
  return ClientError{ClientErrorCode::kProtocol, fmt::format("{}: {}", what, proto::to_string(e)), e};
}

ClientError server_error(const nlohmann::json& reply) {
  ClientError e{ClientErrorCode::kServerError};
  const auto code = reply.find("code");
  e.server_code = code != reply.end() && code->is_string() ? code->get<std::string>() : std::string("error");
  const auto message = reply.find("message");
  e.message = e.server_code;
  if (message != reply.end() && message->is_string()) e.message += ": " + message->get<std::string>();
  return e;
}

Connection::Connection() : socket_(io_) {}

ClientResult<void> Connection::connect(const std::string& host, uint16_t port, Millis timeout) {
  boost::system::error_code ec;
  asio::ip::tcp::resolver resolver(io_);
  const auto endpoints = resolver.resolve(host, std::to_string(port), ec);
  if (ec) return fail(ClientErrorCode::kConnect, fmt::format("resolve {}: {}", host, ec.message()));
  bool done = false;
  asio::async_connect(socket_, endpoints, [&](const boost::system::error_code& e, const asio::ip::tcp::endpoint&) {
    ec = e;
    done = true;
  });
  io_.run_for(timeout);
  io_.restart();
  if (!done) {
    socket_.close(ec);
    return fail(ClientErrorCode::kConnect, fmt::format("connect {}:{}: timed out", host, port));
  }
  if (ec) return fail(ClientErrorCode::kConnect, fmt::format("connect {}:{}: {}", host, port, ec.message()));
  socket_.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  return {};
}

ClientResult<proto::Welcome> Connection::handshake(const std::string& client_name, Millis timeout) {
  std::vector<std::byte> hello(64 + client_name.size());
  auto n = proto::encode(proto::Hello{proto::kProtocolVersion, proto::kProtocolVersion, client_name}, hello);
  if (!n) return ClientFail(protocol_error("HELLO", n.error()));
  if (auto s = send_raw(std::span(hello).first(*n)); !s) return ClientFail(std::move(s.error()));
  auto m = read(timeout);
  if (!m) {
    m.error().message = "handshake: " + m.error().message;
    return ClientFail(std::move(m.error()));
  }
  if (m->type == proto::MessageType::kControl) {
    auto j = proto::parse_reply(proto::control_text(m->body));
    if (!j) return ClientFail(protocol_error("handshake reply", j.error()));
    ClientError e = server_error(*j);
    e.message = "handshake refused: " + e.message;
    return ClientFail(std::move(e));
  }
  if (m->type != proto::MessageType::kWelcome)
    return fail(ClientErrorCode::kProtocol, fmt::format("handshake: expected WELCOME, got message type {}", int(m->type)));
  proto::Welcome w;
  if (auto d = proto::decode(m->body, w); !d) return ClientFail(protocol_error("bad WELCOME", d.error()));
  return w;
}

ClientResult<void> Connection::send_request(const proto::ControlRequest& r) {
  proto::ControlRequest req = r;
  if (!req.id) req.id = next_id_++;
  const std::string text = proto::to_json_text(req);
  std::vector<std::byte> buf(proto::kHeaderBytes + text.size());
  if (auto e = proto::encode_control(text, buf); !e) return ClientFail(protocol_error("request", e.error()));
  return send_raw(buf);
}

ClientResult<void> Connection::send_raw(std::span<const std::byte> bytes) {
  boost::system::error_code ec;
  asio::write(socket_, asio::buffer(bytes.data(), bytes.size()), ec);
  if (ec) return fail(ClientErrorCode::kIo, "send: " + ec.message());
  return {};
}

ClientResult<void> Connection::read_exact(std::byte* p, std::size_t n, Clock::time_point deadline) {
  while (n > 0) {
    const auto left = std::chrono::duration_cast<Millis>(deadline - Clock::now()).count();
    if (left <= 0) return fail(ClientErrorCode::kTimeout, "timeout");
    pollfd pfd{socket_.native_handle(), POLLIN, 0};
    const int r = ::poll(&pfd, 1, int(left));
    if (r == 0) return fail(ClientErrorCode::kTimeout, "timeout");
    if (r < 0) continue;  // EINTR
    boost::system::error_code ec;
    const std::size_t got = socket_.read_some(asio::buffer(p, n), ec);
    if (ec) return receive_error(ec);
    p += got;
    n -= got;
  }
  return {};
}

ClientResult<Message> Connection::read(Millis timeout) {
  const auto deadline = Clock::now() + timeout;
  std::array<std::byte, proto::kHeaderBytes> header;
  if (auto r = read_exact(header.data(), header.size(), deadline); !r) return ClientFail(std::move(r.error()));
  auto h = proto::read_header(header);
  if (!h) return ClientFail(protocol_error("bad message header", h.error()));
  buffer_.resize(h->body_length);
  // A header has arrived: the body follows at once; give it the rest of the
  // deadline but at least a second so a frame is never cut in half.
  const auto body_deadline = std::max(deadline, Clock::now() + std::chrono::seconds(1));
  if (auto r = read_exact(buffer_.data(), buffer_.size(), body_deadline); !r) {
    // Half a message has been consumed: the stream cannot be resumed, so this
    // is never the harmless kTimeout a caller would retry the read on.
    if (r.error().code == ClientErrorCode::kTimeout) return fail(ClientErrorCode::kIo, "timed out inside a message");
    return ClientFail(std::move(r.error()));
  }
  return Message{h->type, buffer_};
}

void Connection::set_receive_buffer(int bytes) {
  boost::system::error_code ec;
  socket_.set_option(asio::socket_base::receive_buffer_size(bytes), ec);
}

void Connection::close() {
  boost::system::error_code ec;
  socket_.close(ec);
}

int Connection::native_handle() { return socket_.native_handle(); }

}  // namespace posecast::client
