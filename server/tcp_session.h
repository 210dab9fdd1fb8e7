#pragma once
// TcpSession: a Session over a raw TCP socket. Reads the framing header,
// then the body; writes each batch with one gathered write (CONVENTIONS.md 12).
#include <array>
#include <span>
#include <vector>

#include <boost/asio/ip/tcp.hpp>

#include "proto/framing.h"
#include "server/session.h"

namespace posecast::server {

class TcpSession final : public Session {
 public:
  TcpSession(boost::asio::ip::tcp::socket socket, SessionRegistry& registry, ControlHandler& control,
             const SessionConfig& config);

 private:
  struct Remote;
  static Remote remote_of(const boost::asio::ip::tcp::socket& socket);
  // By reference: `socket` is moved from only after remote_of has read it.
  TcpSession(boost::asio::ip::tcp::socket&& socket, Remote remote, SessionRegistry& registry, ControlHandler& control,
             const SessionConfig& config);
  void read_message() override;
  void read_body(std::size_t length, proto::MessageType type);
  void write_gathered() override;
  // Non-blocking since the constructor, unless that failed.
  bool writes_fanout_batch() const override { return socket_.non_blocking(); }
  void write_fanout_batch() override;
  void finish_fanout_write() override;
  // gather()'s tail `rest` through async_write; on_write gets `written` + its bytes.
  void write_rest(std::span<const boost::asio::const_buffer> rest, std::size_t written);
  void shutdown_transport() override;
  std::shared_ptr<TcpSession> self() { return std::static_pointer_cast<TcpSession>(shared_from_this()); }

  boost::asio::ip::tcp::socket socket_;
  std::array<std::byte, proto::kHeaderBytes> header_{};
  std::vector<std::byte> body_;  // charged to the peer's budget at its capacity
  // What write_fanout_batch did, for finish_fanout_write.
  std::span<const boost::asio::const_buffer> fanout_rest_;
  std::size_t fanout_written_ = 0;
  boost::system::error_code fanout_error_;
};

}  // namespace posecast::server
