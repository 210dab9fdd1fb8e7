#pragma once
// Session: one client connection. Owns its socket, lives through
// shared_from_this(), keeps exactly one write in flight. Outgoing data:
//  * an ordered queue of control replies and SKELETON messages, never
//    dropped; more than kMaxQueuedReplies unsent replies disconnects;
//  * per subscription, one pending POSE frame: a newer one replaces it
//    (latest wins, counted as dropped). Frame buffers are sized at subscribe
//    time, so a tick's fan-out only copies bytes.
// A write that has not completed for write_timeout, or more than half of the
// frames dropped over that window, disconnects with a reason.
#include <chrono>
#include <deque>
#include <memory>
#include <string>
#include <vector>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <nlohmann/json.hpp>

#include "proto/control.h"
#include "proto/wire.h"
#include "server/avatar_sim.h"

namespace posecast::server {

class SessionRegistry;
class ControlHandler;

inline constexpr std::size_t kMaxQueuedReplies = 64;
// Kernel send buffer per client. Set explicitly: Linux would otherwise grow
// it to megabytes for a client that stops reading, hiding the stall (and the
// memory) from the server. Part of each client's memory budget.
inline constexpr int kSendBufferBytes = 128 * 1024;
// Each subscription holds two frame buffers (at most 2 x 48 KiB for a 1024-joint MAT43 avatar,
// 2 x 0.4 KiB for the demo in TRS_Q): the cap bounds one client's memory.
inline constexpr std::size_t kMaxSubscriptions = 65536;

struct SessionConfig {
  std::chrono::milliseconds handshake_timeout{5000};
  std::chrono::milliseconds write_timeout{5000};  // also the drop-ratio window
  std::chrono::milliseconds flush_timeout{500};   // closing: how long queued bytes may take
};

class Session : public std::enable_shared_from_this<Session> {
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

  // Control side (called by ControlHandler).
  void send_json(const nlohmann::json& j);
  void send_bytes(std::shared_ptr<const std::vector<std::byte>> bytes);
  // Adds or replaces the subscription to `avatar`; queues its SKELETON.
  void subscribe(AvatarSim& avatar, StreamKind kind, uint32_t divisor);
  bool unsubscribe(uint32_t avatar_id);
  std::vector<uint32_t> subscribed_ids() const;

  // Immediate close (reason logged); or send what is queued first, within flush_timeout.
  void close(std::string_view reason);
  void close_after_flush(std::string_view reason);
  bool closed() const { return closed_; }
  const std::string& peer() const { return peer_; }

 private:
  struct Subscription {
    AvatarSim* avatar = nullptr;
    StreamKind kind = StreamKind::kTrsQ;
    uint32_t divisor = 1;
    std::vector<std::byte> pending, inflight;
    std::size_t pending_size = 0, inflight_size = 0;
    bool has_pending = false;
    bool active = true;
  };
  struct OutMessage {
    std::shared_ptr<const std::vector<std::byte>> bytes;
    bool is_reply = false;
  };

  void read_header();
  void read_body(std::size_t length, proto::MessageType type);
  void handle_message(proto::MessageType type);
  void start_write();
  void on_write(const boost::system::error_code& ec, std::size_t bytes);
  void release_subscription(Subscription& s);

  boost::asio::ip::tcp::socket socket_;
  SessionRegistry& registry_;
  ControlHandler& control_;
  const SessionConfig& config_;
  std::string peer_;
  boost::asio::steady_timer handshake_timer_, flush_timer_;
  std::array<std::byte, proto::kHeaderBytes> header_{};
  std::vector<std::byte> body_;
  bool welcomed_ = false;

  std::deque<OutMessage> queue_;
  std::size_t queued_replies_ = 0;
  std::vector<OutMessage> inflight_msgs_;
  std::vector<std::unique_ptr<Subscription>> subs_;
  std::vector<boost::asio::const_buffer> gather_;
  bool write_in_flight_ = false;
  Clock::time_point write_started_{};
  bool closing_ = false, closed_ = false;

  Clock::time_point window_start_ = Clock::now();
  uint64_t window_produced_ = 0, window_dropped_ = 0;
};

}  // namespace posecast::server
