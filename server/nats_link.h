#pragma once
// NatsLink: one connection to a NATS server (libnats), shared by the
// publisher or the relay of this process. It reconnects on its own, forever,
// waiting kNatsReconnectMin doubling to kNatsReconnectMax between rounds, and
// keeps retrying when the first connect fails: neither the tick nor local
// clients ever wait on NATS. Disconnects, reconnects and slow-consumer
// events (a subscription whose pending messages passed its limits; libnats
// drops the excess) are counted in ServerStats. Any thread.
#include <atomic>
#include <chrono>
#include <condition_variable>
#include <mutex>
#include <string>

#include <tl/expected.hpp>

#include "server/server_stats.h"

struct __natsConnection;
struct __natsSubscription;

namespace posecast::server {

inline constexpr std::chrono::milliseconds kNatsReconnectMin{100}, kNatsReconnectMax{2000};

class NatsLink {
 public:
  explicit NatsLink(ServerStats& stats) : stats_(stats) {}
  ~NatsLink() { close(); }
  NatsLink(const NatsLink&) = delete;
  NatsLink& operator=(const NatsLink&) = delete;

  // url: nats://HOST:PORT (comma-separated for a cluster). A server that is
  // not up yet is no error: the link connects when it comes.
  tl::expected<void, std::string> connect(const std::string& url, const std::string& client_name, bool no_echo);
  __natsConnection* connection() const { return nc_; }
  bool connected() const;
  // Closes the connection; subscriptions must be closed first.
  void close();
  // For libnats' callbacks (their closure is this link).
  ServerStats& stats() { return stats_; }
  bool closing() const { return closing_.load(std::memory_order_relaxed); }
  void note_closed();  // libnats' closed callback

 private:
  ServerStats& stats_;
  __natsConnection* nc_ = nullptr;
  std::atomic<bool> closing_{false};
  // Set by libnats' closed callback (connect and close run off the tick, so a lock is fine).
  std::mutex closed_mutex_;
  std::condition_variable closed_cv_;
  bool closed_ = false;
};

// Unsubscribes an async subscription and waits (at most kNatsCloseWait) until
// its callback has returned for the last time, so the callback's closure may
// be destroyed next. Null: nothing.
inline constexpr std::chrono::milliseconds kNatsCloseWait{2000};
void close_subscription(__natsSubscription*& sub);

}  // namespace posecast::server
