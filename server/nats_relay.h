#pragma once
// NatsRelay: an edge server's pose source (PROTOCOL.md §13). It subscribes to
// a scene's frames on NATS and keeps, per avatar, the latest frame in the
// avatar's PoseStream, exactly where a simulating server's tick puts it: the
// fan-out, the sessions and the UDP channel then serve it as they serve any
// avatar, under the same limits. The edge runs no simulation.
//
// Threads. libnats delivers the frame subscription on one thread of its own
// (the "frame thread"): it is the single producer of every relayed stream,
// as the tick is on a simulating server, and never allocates or locks for a
// known avatar. A frame of an unknown avatar creates its entry (bounded by
// kMaxRelayedAvatars) and sends a `describe` request; the reply, on the
// inbox's thread, is posted to the I/O thread, which builds the AvatarSim,
// appends it to the server's avatars and only then hands the pointer to the
// frame thread (a release store), so `list` and `subscribe` see it at once.
// A relay's tick loop runs with no avatars, so the I/O thread alone owns the
// avatar list.
//
// Bytes. A frame is checked whole (framing, header, every value with
// proto's decoder against the avatar's SKELETON) and copied unchanged but
// for its avatar_id, which becomes this server's id for the avatar: sequence,
// tick, clip, time and payload are the publisher's, so TRS_Q is bit for bit.
//
// Scene changes. A description names one avatar instance (publisher
// server_id and generation). A `joined` notice, or a frame whose sequence
// steps back (a publisher that restarted while its `joined` was lost), holds
// the avatar (its frames are dropped) and describes it again; a reply for
// another instance replaces the AvatarSim under the same id and moves its
// subscribers (`avatar_reloaded`, then the new SKELETON), as a reload on a
// simulating server does. A `left` notice of the described instance, or
// forget_after without frames, removes it (`avatar_removed` to every
// client, gone from `list`). A replaced or removed AvatarSim is freed once
// the frame thread is outside the callback that may have loaded it
// (frame_passes_, odd while inside).
//
// Staleness. Every kRelayStaleCheck the I/O thread marks an avatar stale when
// no frame came for kRelayStale, and fresh again on the next; subscribers get
// an `avatar_stale` / `avatar_fresh` event (PROTOCOL.md §13).
#include <atomic>
#include <chrono>
#include <memory>
#include <string>
#include <unordered_map>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/steady_timer.hpp>
#include <tl/expected.hpp>

#include "anim/math.h"
#include "server/avatar_sim.h"
#include "server/nats_link.h"
#include "server/server_stats.h"
#include "server/tick_notifier.h"

struct __natsSubscription;
struct __natsMsg;

namespace posecast::server {

class SessionRegistry;
class UdpChannel;

inline constexpr std::size_t kMaxRelayedAvatars = 65536;
inline constexpr std::chrono::milliseconds kRelayStale{1000}, kRelayStaleCheck{100};
// A stale avatar is removed after this long without frames, so an edge's
// list does not keep the avatars of publishers that are gone for good.
inline constexpr std::chrono::milliseconds kRelayForget{10000};
// A describe request unanswered for this long is sent again (on the next frame).
inline constexpr std::chrono::milliseconds kRelayDescribeRetry{1000};
// libnats' queue for the frame subscription: past it, messages are dropped
// and a slow-consumer event counted (latest wins per avatar anyway).
inline constexpr int kRelayPendingMessages = 65536;
inline constexpr int kRelayPendingBytes = 64 << 20;

struct NatsRelayOptions {
  std::string scene;
  std::string avatars = "*";  // one subject token: a name, or * for all
  std::chrono::milliseconds forget_after = kRelayForget;  // tests shorten it
};

class NatsRelay {
 public:
  NatsRelay(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, SessionRegistry& registry,
            TickNotifier& notifier, ServerStats& stats);
  ~NatsRelay() { close(); }
  NatsRelay(const NatsRelay&) = delete;
  NatsRelay& operator=(const NatsRelay&) = delete;

  tl::expected<void, std::string> open(NatsLink& link, const NatsRelayOptions& options);
  void set_udp(UdpChannel* udp) { udp_ = udp; }  // removed and replaced avatars leave its tracking
  bool is_open() const { return frames_ != nullptr; }
  // I/O thread, before SessionRegistry::fan_out: from now on the next frame
  // wakes the I/O thread again. The frame thread wakes it once per fan-out,
  // not once per frame: a fan-out takes every avatar's latest frame anyway.
  void on_wake() { (void)wake_pending_.exchange(false, std::memory_order_acq_rel); }
  const std::string& scene() const { return scene_; }
  // Unsubscribes and waits for the callbacks to finish; then no thread but
  // the I/O thread touches the relayed avatars.
  void close();

 private:
  struct Entry {
    std::string name;
    std::atomic<AvatarSim*> sim{nullptr};      // set by the I/O thread
    std::atomic<int64_t> last_frame_ns{0};     // frame thread writes
    std::atomic<bool> held{false};             // frame thread sets, I/O thread clears once described
    int64_t describe_sent_ns = 0;              // frame thread
    uint32_t last_sequence = 0;                // frame thread: the newest sequence taken
    bool has_sequence = false;
    // I/O thread: the instance described, and what subscribers were told.
    std::string server_id;
    uint32_t generation = 0;
    bool reported_stale = false;
  };
  struct RetiredSim {
    std::unique_ptr<AvatarSim> sim;
    uint64_t pass;  // frame_passes_ when retired (odd: a callback was inside)
  };
  struct TransparentHash {
    using is_transparent = void;
    std::size_t operator()(std::string_view s) const { return std::hash<std::string_view>{}(s); }
  };
  static void on_frame(__natsConnection*, __natsSubscription*, __natsMsg* msg, void* closure);
  static void on_described(__natsConnection*, __natsSubscription*, __natsMsg* msg, void* closure);
  void take_frame(std::string_view subject, std::span<const std::byte> bytes);
  // Frame thread: the entry of an avatar name, made on first sight; nullptr past kMaxRelayedAvatars.
  Entry* entry_for(std::string_view name, uint32_t& index);
  void describe(uint32_t index, int64_t now_ns);
  void adopt(uint32_t index, const std::vector<std::byte>& reply);
  void on_left(uint32_t index, const std::vector<std::byte>& notice);
  // I/O thread: the avatar leaves `list`; every client gets `avatar_removed`.
  void forget(uint32_t index, std::string_view why);
  // I/O thread: frees `sim` now, or once the frame thread has left the callback that may use it.
  void retire(std::unique_ptr<AvatarSim> sim);
  void collect();
  void check_stale();

  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  SessionRegistry& registry_;
  TickNotifier& notifier_;
  ServerStats& stats_;
  NatsLink* link_ = nullptr;
  UdpChannel* udp_ = nullptr;
  std::chrono::milliseconds forget_after_ = kRelayForget;
  std::string scene_, inbox_;
  __natsSubscription* frames_ = nullptr;
  __natsSubscription* replies_ = nullptr;
  // Entries by index: the slots are fixed at open (the reply thread reads
  // them while the frame thread appends); entry_count_ publishes each new one.
  std::vector<std::unique_ptr<Entry>> entries_;
  std::atomic<uint32_t> entry_count_{0};
  std::atomic<bool> wake_pending_{false};
  std::unordered_map<std::string, uint32_t, TransparentHash, std::equal_to<>> by_name_;  // frame thread
  std::vector<anim::Transform> scratch_locals_;  // the frame thread's decode target
  std::vector<anim::Mat34> scratch_matrices_;
  std::atomic<uint64_t> frame_passes_{0};  // +1 entering and +1 leaving each frame callback
  std::vector<RetiredSim> retired_;  // I/O thread
  std::size_t live_ = 0;  // I/O thread: avatars in the list
  boost::asio::steady_timer stale_timer_;
};

}  // namespace posecast::server
