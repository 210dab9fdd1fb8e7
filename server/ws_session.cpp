#include "server/ws_session.h"

#include <boost/beast/websocket.hpp>
#include <fmt/format.h>

#include "proto/control.h"
#include "proto/framing.h"
#include "server/session_registry.h"

namespace posecast::server {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace websocket = beast::websocket;

struct WsSession::Remote {
  asio::ip::address address;
  std::string name;
};

WsSession::Remote WsSession::remote_of(const beast::tcp_stream& stream) {
  boost::system::error_code ec;
  const auto ep = stream.socket().remote_endpoint(ec);
  if (ec) return {{}, "?"};
  return {ep.address(), fmt::format("{}:{}", ep.address().to_string(), ep.port())};
}

WsSession::WsSession(beast::tcp_stream&& stream, SessionRegistry& registry, ControlHandler& control,
                     const SessionConfig& config)
    : WsSession(std::move(stream), remote_of(stream), registry, control, config) {}

WsSession::WsSession(beast::tcp_stream&& stream, Remote remote, SessionRegistry& registry, ControlHandler& control,
                     const SessionConfig& config)
    : Session(Transport::kWebSocket, stream.get_executor(), remote.address, std::move(remote.name), registry, control,
              config),
      ws_(CorkedStream(std::move(stream))) {
  boost::system::error_code ec;
  auto& socket = beast::get_lowest_layer(ws_).socket();
  socket.set_option(asio::ip::tcp::no_delay(true), ec);  // CONVENTIONS.md 12
  socket.set_option(asio::socket_base::send_buffer_size(kSendBufferBytes), ec);
  // The Session keeps the handshake, idle and write deadlines, as for TCP;
  // Beast's own timeout bounds only the opening and closing handshakes.
  beast::get_lowest_layer(ws_).expires_never();
  ws_.set_option(websocket::stream_base::timeout{config.handshake_timeout, websocket::stream_base::none(), false});
  ws_.set_option(websocket::stream_base::decorator(
      [](websocket::response_type& res) { res.set(beast::http::field::server, "posecast"); }));
  // The same bound as TCP's: a client's message is a header and a control body.
  ws_.read_message_max(proto::kHeaderBytes + proto::kMaxControlBytes);
}

void WsSession::accept(const HttpRequest& upgrade) {
  ws_.async_accept(upgrade, [self = self()](const boost::system::error_code& ec) {
    // Not admitted yet: nothing to log or unregister, the socket just closes.
    if (ec) return self->shutdown_transport();
    self->registry().admit(self);
  });
}

void WsSession::read_message() {
  read_buffer_.clear();
  ws_.async_read(read_buffer_, [self = self()](const boost::system::error_code& ec, std::size_t) { self->on_read(ec); });
}

void WsSession::on_read(const boost::system::error_code& ec) {
  if (closed()) return;
  if (ec == websocket::error::closed) return close("peer closed");
  // Beast has already failed the connection with close code 1009 (too big):
  // no error message can follow it.
  if (ec == websocket::error::message_too_big)
    return close(fmt::format("a message over {} bytes", proto::kHeaderBytes + proto::kMaxControlBytes));
  if (ec) return close(ec.message());
  if (read_buffer_.capacity() > charged_read_bytes_) {
    if (!subscriptions().account().charge(read_buffer_.capacity() - charged_read_bytes_))
      return close("over the client memory budget (read buffer)");
    charged_read_bytes_ = read_buffer_.capacity();
  }
  if (!ws_.got_binary()) return reject("protocol_error", "a text WebSocket message: posecast messages are binary");
  const auto data = read_buffer_.cdata();
  const std::span<const std::byte> message(static_cast<const std::byte*>(data.data()), data.size());
  auto h = proto::read_header(message, proto::kMaxControlBytes);
  if (!h) return reject("protocol_error", fmt::format("bad message header: {}", proto::to_string(h.error())));
  if (message.size() != proto::kHeaderBytes + h->body_length)
    return reject("protocol_error", fmt::format("a WebSocket message of {} bytes holds a {}-byte protocol message: "
                                                "each carries exactly one",
                                                message.size(), proto::kHeaderBytes + h->body_length));
  on_message(h->type, message.subspan(proto::kHeaderBytes));
}

void WsSession::write_gathered() {
  CorkedStream& batch = ws_.next_layer();
  for (const asio::const_buffer& b : gather()) batch.append_binary({static_cast<const std::byte*>(b.data()), b.size()});
  if (batch.capacity() > charged_batch_bytes_) {
    if (!subscriptions().account().charge(batch.capacity() - charged_batch_bytes_))
      return close("over the client memory budget (write buffers)");
    charged_batch_bytes_ = batch.capacity();
  }
  batch.flush([self = self()](const boost::system::error_code& ec, std::size_t n) { self->on_write(ec, n); });
}

void WsSession::finish_flush() {
  // Everything queued went out: say goodbye the WebSocket way, then close
  // (the Session's flush timer still bounds this).
  ws_.async_close(websocket::close_code::normal, [self = self()](const boost::system::error_code&) {
    self->close("closed after flush");
  });
}

void WsSession::shutdown_transport() {
  boost::system::error_code ignored;
  auto& socket = beast::get_lowest_layer(ws_).socket();
  socket.shutdown(asio::ip::tcp::socket::shutdown_both, ignored);
  socket.close(ignored);
}

}  // namespace posecast::server
