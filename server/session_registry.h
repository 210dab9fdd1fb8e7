#pragma once
// SessionRegistry: the live sessions, and the per-tick fan-out from the
// avatars' streams to them. I/O thread only.
#include <memory>
#include <string_view>
#include <vector>

#include <boost/asio/io_context.hpp>

#include "server/avatar_sim.h"
#include "server/server_stats.h"

namespace posecast::server {

class Session;

class SessionRegistry {
 public:
  SessionRegistry(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats,
                  bool log_connections)
      : io_(io), avatars_(avatars), stats_(stats), log_(log_connections) {}

  void add(std::shared_ptr<Session> s);
  std::size_t size() const { return sessions_.size(); }
  // Takes each subscribed stream's newest frame once, then offers it to every session.
  void fan_out();
  // A closed session leaves the registry on the next turn of the I/O loop
  // (deferred so a fan-out in progress can keep iterating).
  void remove_later();
  void purge();
  // Graceful stop: every session sends what it has queued, then closes.
  void close_all();
  void log_disconnect(const Session& s, std::string_view reason);
  ServerStats& stats() { return stats_; }

 private:
  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  std::vector<std::shared_ptr<Session>> sessions_;
  bool dirty_ = false;
  bool log_;
};

}  // namespace posecast::server
