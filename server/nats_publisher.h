#pragma once
// NatsPublisher: a peer of the encode-once core that sends every avatar's
// frames to NATS (PROTOCOL.md §13). Like a VMC output it holds a
// StreamSubscriber on each (avatar, published encoding), so the tick encodes
// those frames once for everyone and does no NATS work. After each fan-out
// the I/O thread copies the frames the fan-out took (AvatarSim::io_latest),
// each with its subject, into a bounded ring of preallocated slots; the
// publisher's own thread hands them to libnats. A full ring, or a link that
// is down, drops the frame (counted): the I/O thread never waits on NATS,
// the tick never sees it.
// The avatar set follows the scene (SceneEditor calls on_avatar_added,
// on_avatar_removed, on_avatar_replaced on the I/O thread): each change
// queues a `joined` or `left` notice through the same ring, so on NATS it is
// ordered with the avatar's frames (no frame of a removed avatar after its
// `left`, none of a reloaded one before its `joined`).
// libnats callbacks answer `describe` (an avatar's JSON and SKELETON) and
// `servers` (who publishes which avatars) from bytes the I/O thread rebuilds
// on each change, under a mutex (never taken by the tick or the fan-out).
#include <array>
#include <atomic>
#include <cstdint>
#include <memory>
#include <mutex>
#include <optional>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include <tl/expected.hpp>

#include "server/avatar_sim.h"
#include "server/nats_link.h"
#include "server/nats_subjects.h"
#include "server/scene_observer.h"
#include "server/server_stats.h"

struct __natsSubscription;
struct __natsMsg;

namespace posecast::server {

// Ring slots: kPublishRingTicks ticks' worth of frames of the start-up
// avatars and of as many as may be added (kMaxAddedAvatars), at most this many.
inline constexpr std::size_t kMaxPublishRingSlots = 1u << 16;
inline constexpr std::size_t kPublishRingTicks = 4;
// How long open() listens for other publishers of the scene (duplicates).
inline constexpr std::chrono::milliseconds kPublisherSurvey{300};
// Notices that did not fit the ring wait for the next fan-out; past this many
// the oldest is dropped (counted as queue_full; edges then fall back on
// staleness, PROTOCOL.md §13).
inline constexpr std::size_t kMaxPendingNotices = 4096;

struct NatsPublishOptions {
  std::string scene;
  std::vector<StreamKind> kinds{StreamKind::kTrsQ};
  std::string server_name;  // names this process in errors and describe replies
  uint64_t server_id = 0;
  int hz = 30;
};

class NatsPublisher final : public SceneObserver {
 public:
  NatsPublisher(std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats) : avatars_(avatars), stats_(stats) {}
  ~NatsPublisher() { close(); }
  NatsPublisher(const NatsPublisher&) = delete;
  NatsPublisher& operator=(const NatsPublisher&) = delete;

  // Checks names, answers requests, asks the scene's other publishers which
  // avatars they hold (a duplicate is an error naming both servers; between
  // two publishers starting at once the later-started one refuses), starts
  // the thread and subscribes the streams. Before run().
  tl::expected<void, std::string> open(NatsLink& link, const NatsPublishOptions& options);
  bool is_open() const { return thread_.joinable(); }
  // I/O thread, after SessionRegistry::fan_out.
  void on_fanout();
  // I/O thread, live scene changes (nothing while closed). Added: published
  // from the next fan-out on, after its `joined`. Removed: its channels end
  // now (call before the avatar is retired), `left` follows its last frame.
  // Replaced (reload, same name): the channels move to `replacement`, with a
  // new generation and `joined`.
  void on_avatar_added(AvatarSim& a, const Glb&) override;
  void on_avatar_removed(const AvatarSim& a) override;
  void on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb&) override;
  // While open: an added avatar's name becomes a subject token.
  std::optional<std::string> refuse_name(const std::string& name) const override;
  // Stops answering and publishing; joins the thread.
  void close();

 private:
  struct Channel {
    AvatarSim* avatar = nullptr;
    StreamKind kind = StreamKind::kTrsQ;
    std::string subject;
    StreamSubscriber subscriber;
  };
  // One message for the ring: the subject travels with it, so the
  // publisher's thread reads nothing the I/O thread changes.
  struct Slot {
    std::array<char, kMaxSubjectBytes> subject{};  // NUL-terminated
    uint32_t size = 0;
    std::size_t capacity = 0;
    std::unique_ptr<std::byte[]> bytes;
  };
  struct Notice {
    std::string subject, payload;
  };
  // What the other publishers' `servers` replies and requests say.
  struct Rival {
    std::string server, server_id;
    uint64_t started_us = 0;
    bool surveying = false;
    std::vector<std::string> avatars;
  };
  static void on_request(__natsConnection*, __natsSubscription*, __natsMsg* msg, void* closure);
  void run();
  // I/O thread (or open()): channels, description and `joined` of an avatar.
  void publish_avatar(AvatarSim& a);
  void queue_notice(const std::string& avatar, std::string_view notice, uint32_t generation);
  // The `servers` JSON for this publisher; `surveying` says whether open() is still listening.
  std::string self_json(bool surveying) const;
  void rebuild_servers_reply();
  // A duplicate with `other` that this publisher must give way to: the error, else empty.
  std::string contest(const Rival& other) const;
  static std::optional<Rival> parse_rival(std::string_view text);
  tl::expected<void, std::string> survey(__natsConnection* nc);
  // Copies one message into the ring's next slot; false when the ring is full.
  bool push(std::string_view subject, const std::byte* bytes, std::size_t size);

  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  NatsLink* link_ = nullptr;
  NatsPublishOptions options_;
  std::string server_id_hex_;
  uint64_t started_us_ = 0;  // wall clock at open(): orders publishers that start at once
  uint32_t next_generation_ = 0;  // I/O thread
  std::vector<Channel> channels_;  // I/O thread
  std::unordered_map<std::string, uint32_t> generations_;  // by avatar name; I/O thread
  std::vector<Notice> pending_notices_;  // I/O thread, oldest first
  // Read by libnats' request callbacks, written by the I/O thread (and open()).
  mutable std::mutex replies_mutex_;
  std::unordered_map<std::string, std::vector<std::byte>> descriptions_;  // by avatar name
  std::string servers_reply_;
  std::vector<std::string> names_;  // published avatars, for servers replies
  bool surveying_ = false;  // under replies_mutex_: open() still listens for rivals
  std::string refusal_;  // under replies_mutex_: a rival's request made this publisher give way
  __natsSubscription* requests_ = nullptr;  // describe
  __natsSubscription* servers_ = nullptr;
  // Single-producer (I/O thread), single-consumer (thread_) ring.
  std::vector<Slot> ring_;
  std::atomic<uint64_t> head_{0}, tail_{0};
  std::atomic<uint32_t> wake_{0};
  std::atomic<bool> stopping_{false};
  std::thread thread_;
};

}  // namespace posecast::server
