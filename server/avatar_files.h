#pragma once
// AvatarFiles: each avatar's glTF as GLB bytes, for GET /avatars/NAME.glb.
// Only files named in the scene are served: the URL selects an avatar by
// name, and the path read is the one the scene gave for it. Built-in
// avatars are written by the code `make-avatar` uses. Bytes are made on the
// first request and shared by every avatar of the same file. An avatar added
// or reloaded at run time (SceneEditor) comes with the bytes it was imported
// from, so the mesh served is the skeleton that plays. I/O thread only.
#include <map>
#include <memory>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "server/scene.h"
#include "server/scene_observer.h"

namespace posecast::server {

class AvatarFiles final : public SceneObserver {
 public:
  explicit AvatarFiles(const std::vector<LoadedAvatar>& avatars);

  enum class Miss { kUnknownAvatar, kUnreadable };
  struct Failure {
    Miss miss;
    std::string message;
  };
  tl::expected<Glb, Failure> glb(const std::string& avatar_name);
  // A run-time add or reload: `glb` is served for the name from now on.
  void on_avatar_added(AvatarSim& added, const Glb& glb) override;
  void on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb& glb) override;
  void on_avatar_removed(const AvatarSim& removed) override;

 private:
  struct Source {
    std::string file;  // a path or a builtin: name
    int joints = 0;
    uint64_t seed = 0;
    auto operator<=>(const Source&) const = default;
  };
  std::map<std::string, Source> by_name_;
  std::map<Source, Glb> made_;
  std::map<std::string, Glb> imported_;  // by name: set() at run time; wins over by_name_
};

}  // namespace posecast::server
