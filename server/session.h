#pragma once
// Session: one connected client, a Peer, whatever its transport. It owns the
// protocol's lifecycle, the same for every transport:
//  * HELLO first, within handshake_timeout, else refused; then WELCOME, then
//    CONTROL requests only (executed by the ControlHandler);
//  * no subscription and nothing received for idle_timeout: closed, so
//    silent clients cannot hold the server's slots;
//  * one write in flight: the Peer's SubscriptionSet decides what is sent
//    and when a client is too slow or too costly to keep;
//  * refusals send their error, then close once it is flushed (bounded by
//    flush_timeout).
// A transport (TcpSession, WsSession) derives from it and only moves bytes:
// it reads whole messages and hands them to on_message, writes the gathered
// batch, and shuts its socket down. Lives through shared_from_this().
#include <chrono>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/any_io_executor.hpp>
#include <boost/asio/buffer.hpp>
#include <boost/asio/ip/address.hpp>
#include <boost/asio/steady_timer.hpp>

#include "anim/prefetch.h"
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

enum class Transport : uint8_t { kTcp, kWebSocket };
inline constexpr std::size_t kTransports = 2;
const char* to_string(Transport t);

class Session : public Peer, public std::enable_shared_from_this<Session> {
 public:
  using Clock = std::chrono::steady_clock;

  void start();
  // Refuses the client (server full, bad handshake, malformed input): sends
  // the error, then closes once it is flushed.
  void reject(std::string_view code, std::string_view message);

  // The fan-out, once per tick notification, in three steps so that the
  // socket writes of many sessions can run on several threads
  // (SessionRegistry, --io-threads):
  //  1. prepare_fanout (I/O thread): collect new frames, take the batch.
  //     True when the batch waits for step 2; otherwise any write it
  //     started is on its way as usual.
  //  2. write_fanout_batch (any one thread; nothing else touches the
  //     session meanwhile): non-blocking writes of the batch, touching only
  //     the socket and the batch's buffers.
  //  3. finish_fanout_write (I/O thread): what step 2 did reaches on_write,
  //     and what did not fit goes through the asynchronous write.
  bool prepare_fanout(Clock::time_point now);
  virtual void write_fanout_batch() {}
  virtual void finish_fanout_write() {}
  // A hint for the loops of steps 2 and 3, some sessions ahead: each step
  // starts with a virtual call, whose vtable pointer is the object's first
  // line.
  void prefetch_vtable_pointer() const { anim::prefetch_lines(this, sizeof(void*)); }

  // Immediate close (reason logged); or send what is queued first, within flush_timeout.
  void close(std::string_view reason) final;
  void close_after_flush(std::string_view reason);
  bool closed() const final { return closed_; }
  const std::string& name() const final { return peer_; }
  std::shared_ptr<Peer> shared_peer() final { return shared_from_this(); }
  const std::string& client_name() const { return client_name_; }  // from HELLO; empty before it
  // WELCOME sent: from then on the client reads CONTROL messages (events).
  bool welcomed() const { return welcomed_; }
  const boost::asio::ip::address& address() const { return address_; }
  Transport transport() const { return transport_; }

 protected:
  Session(Transport transport, const boost::asio::any_io_executor& executor, const boost::asio::ip::address& address,
          std::string peer, SessionRegistry& registry, ControlHandler& control, const SessionConfig& config);

  // Transport hooks. read_message: read the next whole message and call
  // on_message (or close/reject on error). write_gathered: write gather()
  // and call on_write when all of it is out or on an error.
  // writes_fanout_batch: the fan-out's batch is left to write_fanout_batch
  // instead of write_gathered. shutdown_transport: close the socket now.
  // finish_flush: every queued byte went out while closing.
  virtual void read_message() = 0;
  virtual void write_gathered() = 0;
  virtual bool writes_fanout_batch() const { return false; }
  virtual void shutdown_transport() = 0;
  virtual void finish_flush() { close("closed after flush"); }

  // One received message, framing header already checked; then reads the next.
  void on_message(proto::MessageType type, std::span<const std::byte> body);
  void on_write(const boost::system::error_code& ec, std::size_t bytes);
  std::span<const boost::asio::const_buffer> gather() const { return gather_; }
  // What is left of `rest` (the tail of gather()) once its first `written`
  // bytes went out; trims the first buffer left in place.
  std::span<const boost::asio::const_buffer> unsent(std::span<const boost::asio::const_buffer> rest, std::size_t written);
  SessionRegistry& registry() { return registry_; }

 private:
  void start_write() final;
  void arm_read_deadline(std::chrono::milliseconds timeout);

  const Transport transport_;
  SessionRegistry& registry_;
  ControlHandler& control_;
  const SessionConfig& config_;
  boost::asio::ip::address address_;
  std::string peer_, client_name_;
  // Before WELCOME the handshake deadline, after it the idle deadline.
  boost::asio::steady_timer read_deadline_, flush_timer_;
  bool welcomed_ = false;
  std::vector<boost::asio::const_buffer> gather_;  // charged to the peer's budget at its capacity
  bool closing_ = false, closed_ = false;
  // In prepare_fanout. Nothing else is queued in that step, so its batch may
  // be left to write_fanout_batch's non-blocking writes (writes_fanout_batch);
  // replies, which a handler sends several at a time, go through the
  // asynchronous write and queue behind it. Holds the round's start.
  std::optional<Clock::time_point> fanout_round_start_;
  bool fanout_batch_ = false;  // prepare_fanout left a batch to write_fanout_batch
};

}  // namespace posecast::server
