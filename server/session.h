#pragma once
// Session: one TCP client, a Peer. Owns its socket, lives through
// shared_from_this(), keeps exactly one write in flight: the Peer's
// SubscriptionSet decides what is sent and when a client is too slow or too
// costly to keep; the Session only reads, writes and keeps the deadlines:
//  * no HELLO within handshake_timeout: refused;
//  * no subscription and nothing received for idle_timeout: closed, so
//    silent clients cannot hold the server's slots.
#include <chrono>
#include <memory>
#include <string>
#include <vector>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>

#include "proto/control.h"
#include "proto/wire.h"
#include "server/peer.h"

namespace posecast::server {

class SessionRegistry;
class ControlHandler;

// Kernel send buffer per client. Set explicitly: Linux would otherwise grow
// it to megabytes for a client that stops reading, hiding the stall (and the
// memory) from the server.
inline constexpr int kSendBufferBytes = 128 * 1024;

struct SessionConfig {
  std::chrono::milliseconds handshake_timeout{5000};
  std::chrono::milliseconds idle_timeout{30000};  // 0: never
  std::chrono::milliseconds flush_timeout{500};   // closing: how long queued bytes may take
  PeerLimits limits;
};

class Session : public Peer, public std::enable_shared_from_this<Session> {
 public:
  using Clock = std::chrono::steady_clock;

  Session(boost::asio::ip::tcp::socket socket, SessionRegistry& registry, ControlHandler& control,
          const SessionConfig& config);

  void start();
  // Refuses the client (server full, bad handshake, malformed input): sends
  // the error, then closes once it is flushed.
  void reject(std::string_view code, std::string_view message);

  // I/O thread, once per tick notification: collect new frames, send.
  void on_fanout(Clock::time_point now);

  // Immediate close (reason logged); or send what is queued first, within flush_timeout.
  void close(std::string_view reason) override;
  void close_after_flush(std::string_view reason);
  bool closed() const override { return closed_; }
  const std::string& name() const override { return peer_; }
  const boost::asio::ip::address& address() const { return address_; }

 private:
  void start_write() override;
  void read_header();
  void read_body(std::size_t length, proto::MessageType type);
  void handle_message(proto::MessageType type);
  void arm_read_deadline(std::chrono::milliseconds timeout);
  void on_write(const boost::system::error_code& ec, std::size_t bytes);

  boost::asio::ip::tcp::socket socket_;
  SessionRegistry& registry_;
  ControlHandler& control_;
  const SessionConfig& config_;
  boost::asio::ip::address address_;
  std::string peer_;
  // Before WELCOME the handshake deadline, after it the idle deadline.
  boost::asio::steady_timer read_deadline_, flush_timer_;
  std::array<std::byte, proto::kHeaderBytes> header_{};
  std::vector<std::byte> body_;  // charged to the peer's budget at its capacity
  bool welcomed_ = false;
  std::vector<boost::asio::const_buffer> gather_;  // charged likewise
  bool closing_ = false, closed_ = false;
};

}  // namespace posecast::server
