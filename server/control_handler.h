#pragma once
// ControlHandler: executes a client's CONTROL requests (list, subscribe,
// unsubscribe, set, stats) against the avatars, and builds the replies.
// I/O thread only; `set` reaches the tick thread through the CommandQueue.
#include <memory>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "server/avatar_sim.h"
#include "server/command_queue.h"
#include "server/server_stats.h"

namespace posecast::server {

class Session;
class TickLoop;

class ControlHandler {
 public:
  ControlHandler(std::vector<std::unique_ptr<AvatarSim>>& avatars, CommandQueue& commands, ServerStats& stats,
                 const TickLoop& tick, uint64_t server_id, double window_s);

  void handle(Session& session, std::string_view text);
  // The WELCOME message, framed (built per client: it carries the clock).
  std::shared_ptr<const std::vector<std::byte>> welcome_message() const;
  nlohmann::json stats_json() const;

 private:
  AvatarSim* find(const std::string& name_or_id) const;

  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  CommandQueue& commands_;
  ServerStats& stats_;
  const TickLoop& tick_;
  uint64_t server_id_;
  double window_s_;
};

// Resident set size of this process in bytes (Linux /proc/self/statm).
uint64_t resident_bytes();

}  // namespace posecast::server
