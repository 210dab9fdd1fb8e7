#include "server/avatar_files.h"

#include "server/avatar_sim.h"

namespace posecast::server {

AvatarFiles::AvatarFiles(const std::vector<LoadedAvatar>& avatars) {
  for (const LoadedAvatar& a : avatars)
    if (a.glb) by_name_.emplace(a.spec.name, a.glb);
}

Glb AvatarFiles::glb(const std::string& avatar_name) const {
  const auto it = by_name_.find(avatar_name);
  return it == by_name_.end() ? nullptr : it->second;
}

void AvatarFiles::on_avatar_added(AvatarSim& added, const Glb& glb) { by_name_.insert_or_assign(added.name(), glb); }

void AvatarFiles::on_avatar_replaced(const AvatarSim&, AvatarSim& replacement, const Glb& glb) {
  by_name_.insert_or_assign(replacement.name(), glb);
}

void AvatarFiles::on_avatar_removed(const AvatarSim& removed) { by_name_.erase(removed.name()); }

}  // namespace posecast::server
