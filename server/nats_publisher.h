#pragma once
// NatsPublisher: a peer of the encode-once core that sends every avatar's
// frames to NATS (PROTOCOL.md §13). Like a VMC output it holds a
// StreamSubscriber on each (avatar, published encoding), so the tick encodes
// those frames once for everyone and does no NATS work. After each fan-out
// the I/O thread copies the frames the fan-out took (AvatarSim::io_latest)
// into a bounded ring of preallocated slots; the publisher's own thread
// hands them to libnats. A full ring, or a link that is down, drops the
// frame (counted): the I/O thread never waits on NATS, the tick never sees it.
// The same thread's libnats callbacks answer `describe` (an avatar's JSON
// and SKELETON) and `servers` (who publishes which avatars) requests from
// immutable bytes built in open().
#include <atomic>
#include <cstdint>
#include <memory>
#include <string>
#include <thread>
#include <unordered_map>
#include <vector>

#include <tl/expected.hpp>

#include "server/avatar_sim.h"
#include "server/nats_link.h"
#include "server/server_stats.h"

struct __natsSubscription;
struct __natsMsg;

namespace posecast::server {

// Ring slots: kPublishRingTicks ticks' worth of frames, at most this many.
inline constexpr std::size_t kMaxPublishRingSlots = 1u << 16;
inline constexpr std::size_t kPublishRingTicks = 4;
// How long open() listens for other publishers of the scene (duplicates).
inline constexpr std::chrono::milliseconds kPublisherSurvey{300};

struct NatsPublishOptions {
  std::string scene;
  std::vector<StreamKind> kinds{StreamKind::kTrsQ};
  std::string server_name;  // names this process in errors and describe replies
  uint64_t server_id = 0;
  int hz = 30;
};

class NatsPublisher {
 public:
  NatsPublisher(std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats) : avatars_(avatars), stats_(stats) {}
  ~NatsPublisher() { close(); }
  NatsPublisher(const NatsPublisher&) = delete;
  NatsPublisher& operator=(const NatsPublisher&) = delete;

  // Checks names, asks the scene's other publishers which avatars they hold
  // (a duplicate is an error naming both servers), answers requests, starts
  // the thread and subscribes the streams. Before run().
  tl::expected<void, std::string> open(NatsLink& link, const NatsPublishOptions& options);
  bool is_open() const { return thread_.joinable(); }
  // I/O thread, after SessionRegistry::fan_out.
  void on_fanout();
  // Stops answering and publishing; joins the thread.
  void close();

 private:
  struct Channel {
    AvatarSim* avatar = nullptr;
    StreamKind kind = StreamKind::kTrsQ;
    std::string subject;
    StreamSubscriber subscriber;
  };
  struct Slot {
    uint32_t channel = 0;
    uint32_t size = 0;
    std::unique_ptr<std::byte[]> bytes;
  };
  static void on_request(__natsConnection*, __natsSubscription*, __natsMsg* msg, void* closure);
  void run();

  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  NatsLink* link_ = nullptr;
  std::string scene_;
  std::vector<Channel> channels_;
  std::unordered_map<std::string, std::vector<std::byte>> descriptions_;  // by avatar name; immutable after open
  std::string servers_reply_;
  __natsSubscription* requests_ = nullptr;  // describe
  __natsSubscription* servers_ = nullptr;
  // Single-producer (I/O thread), single-consumer (thread_) ring.
  std::vector<Slot> ring_;
  std::size_t ring_bytes_ = 0;  // each slot's capacity
  std::atomic<uint64_t> head_{0}, tail_{0};
  std::atomic<uint32_t> wake_{0};
  std::atomic<bool> stopping_{false};
  std::thread thread_;
};

}  // namespace posecast::server
