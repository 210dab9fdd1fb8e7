#pragma once
// SessionRegistry: the live sessions of every transport, their count per
// source address and per transport, who is admitted (max_clients,
// max_per_address: one policy, whatever the transport), the server-wide
// memory budget they draw on, and the per-tick fan-out from the avatars'
// streams to them. I/O thread only.
#include <array>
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
#include "server/session.h"

namespace posecast::server {

class UdpChannel;

struct AdmissionLimits {
  std::size_t max_clients = 1024;
  std::size_t max_per_address = 256;  // connections from one source address; 0 = no cap
};

class SessionRegistry {
 public:
  SessionRegistry(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats,
                  std::size_t memory_budget_bytes, AdmissionLimits limits, bool log_connections)
      : io_(io), avatars_(avatars), stats_(stats), limits_(limits), log_(log_connections) {
    budget_.limit = memory_budget_bytes;
  }

  // Adds and starts a new session, or refuses it (`server_full`,
  // `address_limit`: the error is sent, then it closes).
  void admit(const std::shared_ptr<Session>& s);
  std::size_t size() const { return sessions_.size(); }
  // Takes each subscribed stream's newest frame once, then offers it to every session.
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
  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  MemoryBudget budget_;
  std::vector<std::shared_ptr<Session>> sessions_;
  AdmissionLimits limits_;
  std::map<boost::asio::ip::address, std::size_t> per_address_;
  std::array<std::size_t, kTransports> per_transport_{};
  std::function<void()> on_all_closed_;
  bool dirty_ = false, stopping_ = false;
  bool log_;
};

}  // namespace posecast::server
