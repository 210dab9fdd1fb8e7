#pragma once
// WsSession: a Session over WebSocket (RFC 6455, Boost.Beast). One binary
// WebSocket message carries exactly one protocol message, framing header
// included, the same bytes as on TCP, in both directions (PROTOCOL.md §11).
// Made by HttpSession on an upgrade of /stream; admitted by the registry
// once the opening handshake is done. Frames the gathered batch into its
// CorkedStream, which sends it with one write.
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/http/empty_body.hpp>
#include <boost/beast/http/message.hpp>
#include <boost/beast/websocket/stream.hpp>

#include "server/corked_stream.h"
#include "server/session.h"

namespace posecast::server {

using HttpRequest = boost::beast::http::request<boost::beast::http::empty_body>;

class WsSession final : public Session {
 public:
  WsSession(boost::beast::tcp_stream&& stream, SessionRegistry& registry, ControlHandler& control,
            const SessionConfig& config);
  // Completes the opening handshake for `upgrade`, then the registry admits it.
  void accept(const HttpRequest& upgrade);

 private:
  struct Remote;
  static Remote remote_of(const boost::beast::tcp_stream& stream);
  // By reference: `stream` is moved from only after remote_of has read it.
  WsSession(boost::beast::tcp_stream&& stream, Remote remote, SessionRegistry& registry, ControlHandler& control,
            const SessionConfig& config);
  void read_message() override;
  void on_read(const boost::system::error_code& ec);
  void write_gathered() override;
  void shutdown_transport() override;
  void finish_flush() override;
  std::shared_ptr<WsSession> self() { return std::static_pointer_cast<WsSession>(shared_from_this()); }

  boost::beast::websocket::stream<CorkedStream> ws_;
  boost::beast::flat_buffer read_buffer_;  // charged to the peer's budget at its capacity
  std::size_t charged_read_bytes_ = 0, charged_batch_bytes_ = 0;
};

}  // namespace posecast::server
