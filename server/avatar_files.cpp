#include "server/avatar_files.h"

#include <fmt/format.h>

#include "anim/rig_document.h"
#include "server/avatar_sim.h"

namespace posecast::server {

AvatarFiles::AvatarFiles(const std::vector<LoadedAvatar>& avatars) {
  for (const LoadedAvatar& a : avatars) {
    Source s{a.spec.file};
    if (a.spec.file == kBuiltinRandom) s.joints = a.spec.joints, s.seed = a.spec.seed;
    by_name_.emplace(a.spec.name, std::move(s));
  }
}

tl::expected<Glb, AvatarFiles::Failure> AvatarFiles::glb(const std::string& avatar_name) {
  if (const auto imported = imported_.find(avatar_name); imported != imported_.end()) return imported->second;
  const auto it = by_name_.find(avatar_name);
  if (it == by_name_.end()) return tl::unexpected(Failure{Miss::kUnknownAvatar, "no avatar of that name"});
  const Source& source = it->second;
  if (const auto made = made_.find(source); made != made_.end()) return made->second;
  std::vector<uint8_t> bytes;
  if (source.file == kBuiltinDemo) {
    bytes = anim::write_glb(anim::make_demo_humanoid());
  } else if (source.file == kBuiltinRandom) {
    bytes = anim::write_glb(anim::make_random_rig(source.joints, source.seed));
  } else {
    auto read = anim::read_as_glb(source.file);
    // Not cached: the operator may fix the file while the server runs.
    if (!read) return tl::unexpected(Failure{Miss::kUnreadable, read.error().message});
    bytes = std::move(*read);
  }
  auto glb = std::make_shared<const std::vector<uint8_t>>(std::move(bytes));
  made_.emplace(source, glb);
  return glb;
}

void AvatarFiles::on_avatar_added(AvatarSim& added, const Glb& glb) { imported_.insert_or_assign(added.name(), glb); }

void AvatarFiles::on_avatar_replaced(const AvatarSim&, AvatarSim& replacement, const Glb& glb) {
  imported_.insert_or_assign(replacement.name(), glb);
}

void AvatarFiles::on_avatar_removed(const AvatarSim& removed) {
  imported_.erase(removed.name());
  by_name_.erase(removed.name());
}

}  // namespace posecast::server
