#pragma once
// SessionRegistry: the live sessions, their count per source address, the
// server-wide memory budget they draw on, and the per-tick fan-out from the
// avatars' streams to them. I/O thread only.
#include <functional>
#include <map>
#include <memory>
#include <string_view>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/address.hpp>

#include "server/avatar_sim.h"
#include "server/memory_budget.h"
#include "server/server_stats.h"

namespace posecast::server {

class Session;

class SessionRegistry {
 public:
  SessionRegistry(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats,
                  std::size_t memory_budget_bytes, bool log_connections)
      : io_(io), avatars_(avatars), stats_(stats), log_(log_connections) {
    budget_.limit = memory_budget_bytes;
  }

  void add(std::shared_ptr<Session> s);
  std::size_t size() const { return sessions_.size(); }
  std::size_t connections_from(const boost::asio::ip::address& a) const;
  // Takes each subscribed stream's newest frame once, then offers it to every session.
  void fan_out();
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
  MemoryBudget& memory_budget() { return budget_; }

 private:
  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  MemoryBudget budget_;
  std::vector<std::shared_ptr<Session>> sessions_;
  std::map<boost::asio::ip::address, std::size_t> per_address_;
  std::function<void()> on_all_closed_;
  bool dirty_ = false;
  bool log_;
};

}  // namespace posecast::server
