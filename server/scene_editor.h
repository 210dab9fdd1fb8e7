#pragma once
// SceneEditor: live scene changes (add_avatar, remove_avatar, reload:
// PROTOCOL.md §4). The I/O thread owns the avatar table (index = id; a
// removed avatar leaves nullptr, ids are never reused); each change builds a
// new AvatarList for the tick and publishes it (TickAvatars). Files are
// resolved, read and imported on a worker thread; the new AvatarSim is built
// and swapped in on the I/O thread. The old avatar is freed once the tick has
// passed the swap. I/O thread only, but for the worker's own job.
#include <filesystem>
#include <memory>
#include <optional>
#include <set>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/thread_pool.hpp>
#include <tl/expected.hpp>

#include "proto/control.h"
#include "server/avatar_files.h"
#include "server/avatar_list.h"
#include "server/avatar_sim.h"
#include "server/import_cache.h"
#include "server/scene.h"
#include "server/scene_observer.h"

namespace posecast::server {

class Peer;
class SessionRegistry;
class UdpChannel;

// Avatars added at run time that are alive at once, and imports queued on the worker.
inline constexpr std::size_t kMaxAddedAvatars = 256;
inline constexpr std::size_t kMaxPendingImports = 8;
// Ids handed out over the server's life (never reused): bounds the table an
// add/remove loop grows.
inline constexpr std::size_t kMaxAvatarIds = kMaxAvatars + 65536;

// A named error: `code` for the error reply (PROTOCOL.md §4), `message` for people.
struct SceneEditError {
  std::string code, message;
};

// A file under `assets` (a canonical folder), read whole: the path is
// relative, has no "..", and resolves (symlinks followed) inside `assets`;
// the file is opened first and its opened path checked again, so a link
// swapped in between is caught. Errors: outside_assets, import_failed.
struct AssetBytes {
  std::vector<uint8_t> bytes;
  std::filesystem::path path;  // canonical
};
tl::expected<AssetBytes, SceneEditError> read_asset(const std::filesystem::path& assets, const std::string& relative);

class SceneEditor {
 public:
  // `assets`: --assets (empty: only builtin avatars can be added).
  // `scene`: the start-up avatars, whose imports later adds of the same
  // bytes share.
  SceneEditor(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, TickAvatars& tick_avatars,
              SessionRegistry& registry, std::filesystem::path assets, const std::vector<LoadedAvatar>& scene);
  ~SceneEditor();  // waits for the import in progress
  // A reload moves UDP subscriptions too (SessionRegistry::rebind).
  void set_udp(UdpChannel* udp) { udp_ = udp; }
  // Told of every add, reload and remove, in the order added.
  void add_observer(SceneObserver* observer) { observers_.push_back(observer); }
  // A relay server's avatars come from NATS only: edits are refused.
  void set_relay(bool relay) { relay_ = relay; }

  void add(Peer& peer, const proto::ControlRequest& req);
  void remove(Peer& peer, const proto::ControlRequest& req);
  void reload(Peer& peer, const proto::ControlRequest& req);
  // Frees the lists and avatars the tick has passed (after each tick's fan-out).
  void collect() { tick_avatars_.collect(); }

 private:
  using Imported = tl::expected<LoadedAvatar, SceneEditError>;
  // Worker thread: resolve, read, import (or share an import of the same bytes).
  Imported import(AvatarSpec spec);
  struct Job {
    std::weak_ptr<Peer> peer;  // who asked: it may be gone when the import ends
    std::optional<int64_t> request_id;
    std::string name;
    const AvatarSim* old = nullptr;  // reload: the avatar it replaces (used only once found still in the table)
  };
  // `old`: reload (nullptr: add).
  void start_import(Peer& peer, const proto::ControlRequest& req, AvatarSpec spec, const AvatarSim* old);
  // I/O thread: the worker's result, swapped in.
  void finish(const Job& job, Imported imported);
  // Refusals that do not need the file; sends the error and returns true.
  bool refuse_edit(Peer& peer, const proto::ControlRequest& req, AvatarSim** target);
  AvatarSim* find(const std::string& name) const;
  void publish(std::vector<std::unique_ptr<AvatarSim>> retired);

  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  TickAvatars& tick_avatars_;
  SessionRegistry& registry_;
  std::filesystem::path assets_;
  UdpChannel* udp_ = nullptr;
  std::vector<SceneObserver*> observers_;
  bool relay_ = false;
  std::set<std::string> pending_;  // names with an import on the worker
  std::set<uint32_t> added_ids_;  // live avatars that add_avatar made (kMaxAddedAvatars)
  ImportCache imports_;  // the worker's; declared before it, so that it outlives the worker's last job
  boost::asio::thread_pool worker_{1};
};

}  // namespace posecast::server
