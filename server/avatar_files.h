#pragma once
// AvatarFiles: each avatar's glTF as GLB bytes, for GET /avatars/NAME.glb.
// The URL selects an avatar by name, and what is served is the GLB its
// skeleton and clips were parsed from (LoadedAvatar::glb, shared by the
// avatars of one import): a start-up avatar's as loaded, an avatar added or
// reloaded at run time (SceneEditor) as imported then. So the mesh served is
// the skeleton that plays, also after its file on disk changed, until a
// reload. I/O thread only.
#include <map>
#include <string>
#include <vector>

#include "server/scene.h"
#include "server/scene_observer.h"

namespace posecast::server {

class AvatarFiles final : public SceneObserver {
 public:
  explicit AvatarFiles(const std::vector<LoadedAvatar>& avatars);

  // nullptr: no avatar of that name (or none with a file, such as a relayed one).
  Glb glb(const std::string& avatar_name) const;
  void on_avatar_added(AvatarSim& added, const Glb& glb) override;
  void on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb& glb) override;
  void on_avatar_removed(const AvatarSim& removed) override;

 private:
  std::map<std::string, Glb> by_name_;
};

}  // namespace posecast::server
