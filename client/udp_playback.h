#pragma once
// UdpPlayback: the receive side that `verify`, `watch` and `render --udp`
// share (PROTOCOL.md §12). The SKELETONs come on the TCP session; frames come
// as datagrams on a UDP socket, through the impairment simulator when asked
// (--impair), decoded by proto::UdpReceiver (acks sent back as frames come),
// and pushed into a JitterBuffer per avatar. play() samples every buffer at
// one time into its avatar's AvatarView (locals, then world matrices and
// palette), so the commands draw, print or check the same poses.
//
// Per avatar it also remembers, for the frames the buffer can still play,
// their clip and whether one clip at one time explains them (not blended, not
// live), so that a playout is checked against the file only when both frames
// it interpolates are.
#include <array>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <nlohmann/json.hpp>

#include "client/client_error.h"
#include "client/connection.h"
#include "client/jitter_buffer.h"
#include "client/local_reference.h"
#include "client/stream_decoder.h"
#include "netsim/impairment.h"
#include "proto/handshake.h"
#include "proto/udp_receiver.h"

namespace posecast::client {

struct UdpPlayoutOptions {
  std::string impair;           // netsim::parse_impairment's text; empty: none
  double jitter_buffer_ms = 0;  // 0: three send intervals
};

// What the TCP session set up: its subscribed reply holds "udp".
struct UdpSession {
  Connection& conn;
  const proto::Welcome& welcome;
  const std::vector<uint32_t>& avatars;
  const nlohmann::json& reply;
  std::string host;
  uint32_t divisor = 1;
};

struct UdpAvatarPlayout {
  AvatarView* view = nullptr;  // its SKELETON; play() writes the shown pose into view->locals and its models
  std::unique_ptr<JitterBuffer> buffer;
  Playout last;  // the newest play(): kEmpty until the first frame
  uint64_t frames = 0, blended = 0, bytes = 0;  // complete frames; blended ones (§6 flags); datagram bytes
  // The newest complete frame's world transform when it was root moved (§6),
  // not interpolated: render --udp draws the played pose there.
  std::optional<proto::WorldTransform> world;
  // Stalls count from the first moving playout: before it the buffer holds
  // its first frame while it fills (the playout delay).
  bool started = false;
  Micros last_moving{0};
  uint64_t held = 0;
  // The longest run of held playouts, and apart from it the longest one that
  // an --impair outage explains: one overlapping the outage window, stretched
  // by the link's delay and jitter and the playout delay, through which the
  // outage's last frames would still have been played.
  double longest_stall_ms = 0, outage_stall_ms = 0;

  // The clip `p` shows when one clip at the played times explains it (both
  // its frames held here, neither blended nor live, the same clip).
  std::optional<uint16_t> checkable_clip(const Playout& p) const;  // never for root-moved frames (in place)
  void remember(const proto::PoseDatagramHeader& h, uint32_t step);

 private:
  struct FrameInfo {
    bool used = false, sampled = false;  // sampled: neither blended nor live
    uint32_t sequence = 0;
    uint16_t clip = 0;
  };
  std::array<FrameInfo, JitterBuffer::kFrames> frames_{};  // by (sequence / step) mod kFrames, as the buffer
  uint32_t step_ = 1;
};

struct UdpCounters {
  uint64_t datagrams = 0, bytes = 0, deltas = 0, keyframes = 0, dropped = 0;
};

class UdpPlayback {
 public:
  // Reads the session's SKELETONs (checked against `reference` when given)
  // within `setup`, opens the UDP socket and sends the first ack, which binds
  // its endpoint at the server.
  static ClientResult<std::unique_ptr<UdpPlayback>> open(const UdpSession& session, const UdpPlayoutOptions& options,
                                                         const LocalReference* reference, Millis setup);
  UdpPlayback(const UdpPlayback&) = delete;
  UdpPlayback& operator=(const UdpPlayback&) = delete;

  // Microseconds since open(): the clock every buffer runs on.
  Micros now() const;
  // Takes every datagram that has arrived (and that the simulator releases
  // by now), decodes it, pushes complete frames, acks; returns the frames
  // completed. Call about every millisecond.
  std::size_t receive(Micros now);
  // Samples every avatar's buffer at now into its view (models rebuilt).
  void play(Micros now);

  std::map<uint32_t, UdpAvatarPlayout>& avatars() { return playouts_; }
  const UdpCounters& counters() const { return counters_; }
  Micros tick_period() const { return tick_period_; }
  uint32_t divisor() const { return divisor_; }
  const netsim::ImpairmentSpec& impairment() const { return spec_; }

 private:
  UdpPlayback(uint64_t token, const netsim::ImpairmentSpec& spec);
  void send_ack();

  boost::asio::io_context io_;
  boost::asio::ip::udp::socket socket_;
  boost::asio::ip::udp::endpoint server_;
  netsim::ImpairmentSpec spec_;
  netsim::ImpairedLink link_;
  proto::UdpReceiver receiver_;
  StreamDecoder skeletons_;  // the views: SKELETONs from the session
  std::map<uint32_t, UdpAvatarPlayout> playouts_;
  std::chrono::steady_clock::time_point start_;
  Micros tick_period_{33333}, last_ack_{-1000000};
  uint32_t divisor_ = 1;
  bool any_frame_ = false;
  std::vector<std::byte> rx_;
  std::array<std::byte, proto::kMaxDatagramBytes> ack_{};
  UdpCounters counters_;
};

}  // namespace posecast::client
