#include "client/connection.h"

#include <poll.h>

#include <boost/asio/connect.hpp>
#include <boost/asio/write.hpp>
#include <fmt/format.h>

#include "proto/framing.h"

namespace posecast::client {

namespace asio = boost::asio;
using Clock = std::chrono::steady_clock;

Connection::Connection() : socket_(io_) {}

tl::expected<void, std::string> Connection::connect(const std::string& host, uint16_t port, Millis timeout) {
  boost::system::error_code ec;
  asio::ip::tcp::resolver resolver(io_);
  const auto endpoints = resolver.resolve(host, std::to_string(port), ec);
  if (ec) return tl::unexpected(fmt::format("resolve {}: {}", host, ec.message()));
  bool done = false;
  asio::async_connect(socket_, endpoints, [&](const boost::system::error_code& e, const asio::ip::tcp::endpoint&) {
    ec = e;
    done = true;
  });
  io_.run_for(timeout);
  io_.restart();
  if (!done) {
    socket_.close(ec);
    return tl::unexpected(fmt::format("connect {}:{}: timed out", host, port));
  }
  if (ec) return tl::unexpected(fmt::format("connect {}:{}: {}", host, port, ec.message()));
  socket_.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  return {};
}

tl::expected<proto::Welcome, std::string> Connection::handshake(const std::string& client_name, Millis timeout) {
  std::vector<std::byte> hello(64 + client_name.size());
  auto n = proto::encode(proto::Hello{proto::kProtocolVersion, proto::kProtocolVersion, client_name}, hello);
  if (!n) return tl::unexpected(std::string("client name too long"));
  if (auto s = send_raw(std::span(hello).first(*n)); !s) return tl::unexpected(s.error());
  auto m = read(timeout);
  if (!m) return tl::unexpected("handshake: " + m.error());
  if (m->type == proto::MessageType::kControl) {
    auto j = proto::parse_reply(proto::control_text(m->body));
    return tl::unexpected("handshake refused: " + (j ? j->value("message", std::string("?")) : std::string("?")));
  }
  if (m->type != proto::MessageType::kWelcome) return tl::unexpected(std::string("handshake: expected WELCOME"));
  proto::Welcome w;
  if (auto d = proto::decode(m->body, w); !d) return tl::unexpected("bad WELCOME: " + std::string(proto::to_string(d.error())));
  return w;
}

tl::expected<void, std::string> Connection::send_request(const proto::ControlRequest& r) {
  proto::ControlRequest req = r;
  if (!req.id) req.id = next_id_++;
  const std::string text = proto::to_json_text(req);
  std::vector<std::byte> buf(proto::kHeaderBytes + text.size());
  if (!proto::encode_control(text, buf)) return tl::unexpected(std::string("request too large"));
  return send_raw(buf);
}

tl::expected<void, std::string> Connection::send_raw(std::span<const std::byte> bytes) {
  boost::system::error_code ec;
  asio::write(socket_, asio::buffer(bytes.data(), bytes.size()), ec);
  if (ec) return tl::unexpected("send: " + ec.message());
  return {};
}

tl::expected<void, std::string> Connection::read_exact(std::byte* p, std::size_t n, Clock::time_point deadline) {
  while (n > 0) {
    const auto left = std::chrono::duration_cast<Millis>(deadline - Clock::now()).count();
    if (left <= 0) return tl::unexpected(std::string("timeout"));
    pollfd pfd{socket_.native_handle(), POLLIN, 0};
    const int r = ::poll(&pfd, 1, int(left));
    if (r == 0) return tl::unexpected(std::string("timeout"));
    if (r < 0) continue;  // EINTR
    boost::system::error_code ec;
    const std::size_t got = socket_.read_some(asio::buffer(p, n), ec);
    if (ec) return tl::unexpected(ec == asio::error::eof ? std::string("server closed the connection") : ec.message());
    p += got;
    n -= got;
  }
  return {};
}

tl::expected<Message, std::string> Connection::read(Millis timeout) {
  const auto deadline = Clock::now() + timeout;
  std::array<std::byte, proto::kHeaderBytes> header;
  if (auto r = read_exact(header.data(), header.size(), deadline); !r) return tl::unexpected(r.error());
  auto h = proto::read_header(header);
  if (!h) return tl::unexpected("bad message header: " + std::string(proto::to_string(h.error())));
  buffer_.resize(h->body_length);
  // A header has arrived: the body follows at once; give it the rest of the
  // deadline but at least a second so a frame is never cut in half.
  const auto body_deadline = std::max(deadline, Clock::now() + std::chrono::seconds(1));
  if (auto r = read_exact(buffer_.data(), buffer_.size(), body_deadline); !r) return tl::unexpected(r.error());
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
