#pragma once
// SessionRegistry: the live sessions of every transport, their count per
// source address and per transport, who is admitted (max_clients,
// max_per_address: one policy, whatever the transport), the server-wide
// memory budget they draw on, and the per-tick fan-out from the avatars'
// streams to them. I/O thread only, but for the fan-out's socket writes,
// which it spreads over its writer threads (--io-threads; see fan_out).
#include <array>
#include <functional>
#include <map>
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/address.hpp>
#include <tl/expected.hpp>

#include "server/avatar_sim.h"
#include "server/histogram.h"
#include "server/memory_budget.h"
#include "server/server_stats.h"
#include "server/session.h"
#include "server/thread_team.h"

namespace posecast::server {

class UdpChannel;

// --io-threads: the I/O thread plus at most 63 writer threads
// (posecast-io63 fits pthread's 15 characters).
inline constexpr int kMaxIoThreads = 64;
// Checks an --io-threads value: 1 .. kMaxIoThreads.
tl::expected<int, std::string> check_io_threads(int threads);

struct AdmissionLimits {
  std::size_t max_clients = 1024;
  std::size_t max_per_address = 256;  // connections from one source address; 0 = no cap
};

class SessionRegistry {
 public:
  SessionRegistry(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats,
                  std::size_t memory_budget_bytes, AdmissionLimits limits, bool log_connections, int io_threads = 1);

  // The writer threads (posecast-io1, ...), before the first fan-out; and
  // their end, not during one. Nothing to do with one I/O thread.
  void start_writers() { writers_.start(); }
  void stop_writers() { writers_.stop(); }
  int io_threads() const { return writers_.size(); }

  // Adds and starts a new session, or refuses it (`server_full`,
  // `address_limit`: the error is sent, then it closes).
  void admit(const std::shared_ptr<Session>& s);
  std::size_t size() const { return sessions_.size(); }
  // Takes each subscribed stream's newest frame once, then offers it to
  // every session. The TCP sessions' batches are then written by the writer
  // threads, all at once, each an equal share of them, the I/O thread being
  // writer 0: the kernel's send path is nearly all of a fan-out's CPU
  // (BENCHMARKS.md), and it is the part that spreads. The frames, the
  // subscriptions and their counts stay the I/O thread's; WebSocket batches
  // go out through their asynchronous write, as every other write does.
  void fan_out();
  // A server-initiated CONTROL message (an event about one avatar) to every
  // peer subscribed to it; a peer whose limits it breaks is closed.
  void send_to_subscribers(uint32_t avatar_id, const nlohmann::json& event);
  // The same to every peer past its handshake (an avatar that appeared, say).
  void send_to_all(const nlohmann::json& event);
  // remove_avatar: every peer's subscription to it ends (its unsent frame
  // with it), then every peer gets `event`.
  void drop_avatar(uint32_t avatar_id, const nlohmann::json& event);
  // reload: each subscription to `old` ends and one like it (kind, divisor,
  // UDP) starts on `replacement` (same id): `event`, then its SKELETON.
  void rebind(const AvatarSim& old, AvatarSim& replacement, const nlohmann::json& event, UdpChannel* udp);
  // A closed session leaves the registry on the next turn of the I/O loop
  // (deferred so a fan-out in progress can keep iterating).
  void remove_later();
  void purge();
  // Graceful stop: every session sends what it has queued, then closes;
  // `on_all_closed` runs once the last one has left the registry.
  void close_all(std::function<void()> on_all_closed);
  // After the handshake (the HELLO names the client), and on close.
  void log_connect(const Session& s) const;
  void log_disconnect(const Session& s, std::string_view reason) const;
  ServerStats& stats() { return stats_; }
  std::size_t clients(Transport t) const { return per_transport_[std::size_t(t)]; }
  MemoryBudget& memory_budget() { return budget_; }

 private:
  // Times one fan-out round (since `start`) into the since-reset statistics.
  void record_round(Session::Clock::time_point start);

  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  MemoryBudget budget_;
  std::vector<std::shared_ptr<Session>> sessions_;
  AdmissionLimits limits_;
  std::map<boost::asio::ip::address, std::size_t> per_address_;
  std::array<std::size_t, kTransports> per_transport_{};
  // This fan-out's sessions with a batch for the writers. Cleared each
  // round, so it allocates only when a round has more than any before.
  std::vector<Session*> ready_;
  Histogram fanout_us_;  // rounds since the stats reset (ServerStats::sr_fanout_us_*)
  std::function<void()> on_all_closed_;
  bool dirty_ = false, stopping_ = false;
  bool log_;
  ThreadTeam writers_;  // last: its threads stop before the state they write goes
};

}  // namespace posecast::server
