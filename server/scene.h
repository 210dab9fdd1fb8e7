#pragma once
// Scene: which avatars the server plays. Loaded from a JSON file (--config)
// or made of N demo instances (--demo N). Errors name the file, the avatar
// and the field.
#include <filesystem>
#include <map>
#include <memory>
#include <optional>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/gltf_import.h"
#include "anim/playback.h"
#include "anim/root_motion.h"
#include "proto/control.h"
#include "server/vmc_target.h"

namespace posecast::server {

inline constexpr const char* kBuiltinDemo = "builtin:demo";
inline constexpr const char* kBuiltinRandom = "builtin:random";
inline constexpr std::size_t kMaxAvatars = 100000;
// builtin:random joints; with its helper nodes the rig stays under anim::kMaxNodes.
inline constexpr uint64_t kMaxRandomJoints = 1000;
// A scene file is read whole before it is parsed; kMaxAvatars avatars with
// every field set fit (about 13 MB).
inline constexpr std::uint64_t kMaxSceneFileBytes = std::uint64_t(16) << 20;
// Named masks per avatar, and the joints one mask names.
inline constexpr std::size_t kMaxMasks = 32;
inline constexpr std::size_t kMaxMaskJoints = 256;
using proto::kMaxLodPriority;

struct AvatarSpec {
  std::string name;
  std::string file;  // path, "builtin:demo" or "builtin:random"
  int skin = 0;
  std::string clip = "0";  // name or index
  double rate = 1;
  anim::WrapMode wrap = anim::WrapMode::kLoop;
  double phase = 0;  // start offset, seconds
  // "root_motion": "off" | "in_place" | "apply" (anim/root_motion.h, PROTOCOL.md §6).
  anim::RootMotionMode root_motion = anim::RootMotionMode::kOff;
  int joints = 32;   // builtin:random only
  uint64_t seed = 1;  // builtin:random only
  // Level of detail (PROTOCOL.md §4): proto::kLodAuto (the tick budget
  // chooses the update rate) or a fixed rate 1, 2 or 4; under the budget a
  // higher priority is degraded later.
  uint8_t lod = proto::kLodAuto;
  int32_t priority = 0;
  std::optional<uint16_t> vmc_in_port;  // "source": {"vmc": {"port": P}}: played from a VMC sender (--vmc-in)
  std::vector<std::string> vmc_in_allow;  // "source": {"vmc": {…, "allow": [HOST, …]}} (--vmc-in-allow)
  std::map<std::string, std::string> vmc_bones;  // glTF node name -> HumanBodyBones name; empty: built-in or automatic
  // "masks": {"NAME": {"node name": weight in 0..1, …}, …}: each named node
  // and its descendants get the weight, a named descendant overriding its
  // ancestor; nodes under none get 0. builtin:demo adds upper_body and
  // lower_body unless the scene defines masks of those names.
  std::map<std::string, std::map<std::string, double>> masks;
};

// A mask resolved against an avatar's skeleton: one weight per evaluated node.
struct NamedMask {
  std::string name;
  std::vector<float> weights;
};

// A glTF file as GLB bytes, shared by all who serve or keep it.
using Glb = std::shared_ptr<const std::vector<uint8_t>>;

// An avatar ready to simulate: its asset (shared by avatars of one file).
struct LoadedAvatar {
  AvatarSpec spec;
  std::shared_ptr<const anim::GltfAsset> asset;
  int clip = 0;
  std::string source;  // file name sent in SKELETON
  std::vector<NamedMask> masks;
  // The file as GLB, which the asset was parsed from (a .gltf's buffers
  // packed in): what GET /avatars/NAME.glb serves, so that a client samples
  // what plays even after the file on disk changed.
  Glb glb;
};

struct SceneError {
  std::string message;
};

// A parsed scene file. Warnings (unknown fields, which are ignored) name the
// file, the avatar and the field; the caller prints them, loading goes on.
struct SceneFile {
  std::vector<AvatarSpec> avatars;
  std::vector<VmcTarget> vmc_out;  // top-level "vmc_out": ["HOST[:PORT][@AVATAR]", …], as --vmc-out
  std::vector<std::string> warnings;
};

tl::expected<SceneFile, SceneError> parse_scene(const std::string& json_text, const std::string& path);
tl::expected<SceneFile, SceneError> read_scene_file(const std::string& path);
// N instances of the built-in avatar, demo-0 .. demo-(N-1), phases spread over the walk.
std::vector<AvatarSpec> demo_scene(int count);
// One avatar of an imported asset (parsed from `glb`): checks skin and clip, resolves the masks.
tl::expected<LoadedAvatar, SceneError> load_avatar(const AvatarSpec& spec, std::shared_ptr<const anim::GltfAsset> asset, Glb glb);
// What the scene editor's ImportCache knows an import by: a builtin with its
// joints and seed, a file by its canonical path (`resolved`, or the spec's
// file made canonical when empty), so that a scene file's path and an
// add_avatar's path relative to --assets name one file alike.
std::string import_key(const AvatarSpec& spec, const std::filesystem::path& resolved = {});
// A builtin's file (builtin:demo, builtin:random) as GLB, and the name its
// import's messages use; nullopt for a spec that names a file.
struct BuiltinGlb {
  std::vector<uint8_t> glb;
  std::string import_name;
};
std::optional<BuiltinGlb> builtin_glb(const AvatarSpec& spec);
// Loads each file the scene names once (two spellings of one path are two
// imports), parsing the GLB it keeps (LoadedAvatar::glb); checks skin and clip.
tl::expected<std::vector<LoadedAvatar>, SceneError> load_scene(const std::vector<AvatarSpec>& specs);

}  // namespace posecast::server
