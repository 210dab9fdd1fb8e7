#include "server/import_cache.h"

#include <algorithm>

namespace posecast::server {

tl::expected<SharedImport, anim::ImportError> ImportCache::get(const std::string& key, std::vector<uint8_t> glb,
                                                              const Import& import) {
  std::erase_if(entries_, [](const auto& e) { return e.second.asset.expired(); });
  if (auto it = entries_.find(key); it != entries_.end()) {
    SharedImport held{it->second.asset.lock(), it->second.glb.lock()};
    if (held.asset && held.glb && *held.glb == glb) return held;
  }
  auto imported = import(glb);
  if (!imported) return tl::unexpected(std::move(imported.error()));
  SharedImport made{std::make_shared<const anim::GltfAsset>(std::move(*imported)),
                    std::make_shared<const std::vector<uint8_t>>(std::move(glb))};
  put(key, made);
  return made;
}

void ImportCache::put(const std::string& key, const SharedImport& held) { entries_[key] = {held.asset, held.glb}; }

std::size_t ImportCache::size() const {
  return std::size_t(std::count_if(entries_.begin(), entries_.end(), [](const auto& e) { return !e.second.asset.expired(); }));
}

}  // namespace posecast::server
