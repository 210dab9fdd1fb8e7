#pragma once
// ControlHandler: executes a peer's CONTROL requests (list, subscribe,
// unsubscribe, set, stats, state; add_avatar, remove_avatar and reload go to
// the SceneEditor) against the avatars, and builds the replies; one
// function per request type. Talks to Peers, whatever their transport.
// I/O thread only; `set` reaches the tick thread through the CommandQueue.
#include <memory>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "proto/control.h"
#include "server/avatar_sim.h"
#include "server/command_queue.h"
#include "server/memory_budget.h"
#include "server/server_stats.h"

namespace posecast::server {

class Peer;
class SceneEditor;
class TickLoop;
class UdpChannel;

// A `list` reply holds avatars until its JSON passes this many bytes, then
// names the next page's offset: pages stay far below kMaxReplyBytes.
inline constexpr std::size_t kListPageBytes = 60u << 10;
// A `state` reply's avatars: each carries up to kMixerStateHistory states
// (about 4 KiB of JSON) and the weights of the masks they use, so 16 stay
// below kMaxReplyBytes for all but masks of tens of thousands of nodes.
inline constexpr std::size_t kMaxStateAvatars = 16;

class ControlHandler {
 public:
  ControlHandler(std::vector<std::unique_ptr<AvatarSim>>& avatars, CommandQueue& commands, ServerStats& stats,
                 const MemoryBudget& memory, const TickLoop& tick, uint64_t server_id, double window_s);

  void handle(Peer& peer, std::string_view text);
  // The WELCOME message, framed (built per client: it carries the clock).
  std::shared_ptr<const std::vector<std::byte>> welcome_message() const;
  nlohmann::json stats_json() const;
  // The `list` reply's page from `offset` (also GET /avatars).
  nlohmann::json list_json(std::optional<int64_t> id, std::size_t offset) const;
  // The `state` reply for `targets`: each one's recorded mixer states.
  nlohmann::json state_json(std::optional<int64_t> id, const std::vector<AvatarSim*>& targets) const;
  const std::vector<std::unique_ptr<AvatarSim>>& avatars() const { return avatars_; }
  // The UDP channel subscriptions with "udp": true use; none (the default):
  // such a subscribe gets `udp_unavailable`.
  void set_udp(UdpChannel* udp) { udp_ = udp; }
  // Where add_avatar, remove_avatar and reload go; none: `scene_fixed` errors.
  void set_scene_editor(SceneEditor* editor) { editor_ = editor; }
  // The `stats` reply's io_threads (--io-threads); 1 unless set.
  void set_io_threads(int n) { io_threads_ = n; }
  // Avatars not removed (the table keeps removed ids empty).
  std::size_t live_avatar_count() const;
  // This server relays the scene (PROTOCOL.md §13): `list` says so.
  void set_relay(std::string scene) { relay_scene_ = std::move(scene); }

 private:
  AvatarSim* find(const std::string& name_or_id) const;
  // Appends the selected avatars; false after an unknown_avatar error reply.
  bool select(Peer& peer, const proto::ControlRequest& req, std::vector<AvatarSim*>& out) const;
  void on_list(Peer& peer, const proto::ControlRequest& req) const;
  void on_subscribe(Peer& peer, const proto::ControlRequest& req) const;
  void on_unsubscribe(Peer& peer, const proto::ControlRequest& req) const;
  void on_set(Peer& peer, const proto::ControlRequest& req) const;
  void on_stats(Peer& peer, const proto::ControlRequest& req) const;
  void on_state(Peer& peer, const proto::ControlRequest& req) const;
  void on_scene_edit(Peer& peer, const proto::ControlRequest& req);

  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  CommandQueue& commands_;
  ServerStats& stats_;
  const MemoryBudget& memory_;
  const TickLoop& tick_;
  uint64_t server_id_;
  double window_s_;
  UdpChannel* udp_ = nullptr;
  SceneEditor* editor_ = nullptr;
  int io_threads_ = 1;
  std::string relay_scene_;
};

// Resident set size of this process in bytes (Linux /proc/self/statm).
uint64_t resident_bytes();

}  // namespace posecast::server
