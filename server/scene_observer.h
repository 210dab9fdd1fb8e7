#pragma once
// SceneObserver: a component that keeps state per avatar beside the avatar
// table (the UDP channel's encoders, the GLB files served over HTTP, the NATS
// publisher, the VMC output) and follows the scene as add_avatar, reload and
// remove_avatar change it. The scene editor tells each observer, on the I/O
// thread, after the table changed and before the tick's list does: an avatar
// that leaves is still allocated then, and the tick frees it only once it
// has passed it, so an observer can end what it holds on it.
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include "server/scene.h"

namespace posecast::server {

class AvatarSim;

class SceneObserver {
 public:
  // Before an add is imported: why this observer could not take an avatar
  // so named (the add is refused with bad_field and that message); nullopt:
  // it can.
  virtual std::optional<std::string> refuse_name(const std::string& name) const {
    (void)name;
    return std::nullopt;
  }
  // `glb`: the file the avatar was imported from, as GLB.
  virtual void on_avatar_added(AvatarSim& added, const Glb& glb) = 0;
  // A reload: `replacement` takes `old`'s id and name.
  virtual void on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb& glb) = 0;
  virtual void on_avatar_removed(const AvatarSim& removed) = 0;

 protected:
  ~SceneObserver() = default;
};

}  // namespace posecast::server
