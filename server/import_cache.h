#pragma once
// ImportCache: avatars that add_avatar or reload make from the same bytes
// share one imported asset (skeletons and clips, read-only) and one copy of
// the file, as the instances of one file in the scene do, instead of a copy
// each that every tick samples from its own memory; the start-up scene's
// imports are entered first, so an add of a scene's file shares them too.
// Keyed by import_key (a file's canonical path); a file whose bytes changed
// is imported again. It holds weak pointers only: an asset lives as long as
// an avatar or a GLB download uses it. The scene editor's worker thread
// only (and its constructor, before the worker's first job).
#include <functional>
#include <map>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/gltf_import.h"
#include "server/scene_observer.h"

namespace posecast::server {

struct SharedImport {
  std::shared_ptr<const anim::GltfAsset> asset;
  Glb glb;
};

class ImportCache {
 public:
  // Parses the file; given its GLB bytes (a file already GLB, or what a
  // .gltf and its buffers pack into).
  using Import = std::function<tl::expected<anim::GltfAsset, anim::ImportError>(std::span<const uint8_t> glb)>;
  // The asset and GLB last imported under `key` (import_key) when its GLB is
  // still `glb` byte for byte and something still holds them; otherwise
  // import(glb)'s, which `key` then names (an import that fails is not kept).
  tl::expected<SharedImport, anim::ImportError> get(const std::string& key, std::vector<uint8_t> glb, const Import& import);
  // Enters an import made elsewhere (the start-up scene's) under `key`.
  void put(const std::string& key, const SharedImport& held);
  // Keys with a live entry (for tests).
  std::size_t size() const;

 private:
  struct Entry {
    std::weak_ptr<const anim::GltfAsset> asset;
    std::weak_ptr<const std::vector<uint8_t>> glb;
  };
  std::map<std::string, Entry> entries_;
};

}  // namespace posecast::server
