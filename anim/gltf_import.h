#pragma once
// glTF 2.0 import (.glb, .gltf + .bin). The only file that sees tinygltf
// types; it outputs our own Skeleton / Clip / SkinnedMesh per skin.
//
// tinygltf parses JSON but does not check accessor or bufferView ranges,
// strides, key counts or values: import validates every one of them and
// returns an ImportError naming the file and the offending element.
#include <array>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/clip.h"
#include "anim/skeleton.h"

namespace posecast::anim {

struct SkinnedMesh {
  std::vector<Vec3> positions;  // mesh-local (bind) space
  std::vector<std::array<uint16_t, 4>> joints;  // skin joint indices
  std::vector<std::array<float, 4>> weights;
  std::vector<uint32_t> indices;  // triangles
};

struct SkinAsset {
  Skeleton skeleton;
  std::vector<Clip> clips;  // one per glTF animation, in file order
  std::optional<SkinnedMesh> mesh;
};

struct GltfAsset {
  std::string path;
  std::vector<SkinAsset> skins;
  std::vector<std::string> warnings;  // e.g. skipped morph-weight channels
  std::vector<std::string> clip_names;  // per animation, "" when unnamed
};

struct ImportError {
  std::string message;
};

tl::expected<GltfAsset, ImportError> import_gltf_file(const std::string& path);
// `name` is used in messages; `base_dir` resolves external buffers of .gltf.
tl::expected<GltfAsset, ImportError> import_gltf_memory(std::span<const uint8_t> bytes,
                                                        const std::string& name,
                                                        const std::string& base_dir = ".");

// The file as GLB bytes, for a viewer that builds the mesh and for an import
// that needs no other file: a .glb that carries all its buffers as it is; a
// .gltf, or a .glb that refers to external buffers (read as import reads
// them), repacked into one GLB, every buffer in its BIN chunk, without
// textures, which import never decodes.
tl::expected<std::vector<uint8_t>, ImportError> read_as_glb(const std::string& path);
// The same for a file already read: `name` for messages, `base_dir` as for import_gltf_memory.
tl::expected<std::vector<uint8_t>, ImportError> memory_as_glb(std::span<const uint8_t> bytes, const std::string& name,
                                                              const std::string& base_dir);

// Index of a clip by name, else by a decimal index ("2"); -1 if neither.
int find_clip(const GltfAsset& asset, const std::string& name_or_index);

}  // namespace posecast::anim
