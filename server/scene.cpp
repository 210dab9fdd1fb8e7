#include "server/scene.h"

#include <algorithm>
#include <array>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <set>
#include <string_view>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "anim/file_read.h"
#include "anim/rig_document.h"
#include "server/vmc_input.h"

namespace posecast::server {

namespace {

using Unexpected = tl::unexpected<SceneError>;
using nlohmann::json;

// Every field an avatar may have (README's table); others draw a warning.
constexpr std::array<std::string_view, 15> kAvatarFields = {"name",  "file",   "skin",      "clip",   "rate",  "wrap",       "phase",
                                                            "joints", "seed", "vmc_bones", "source", "masks", "root_motion",
                                                            "lod",    "priority"};
// As many as --vmc-out takes (kMaxVmcTargets).
constexpr std::size_t kMaxSceneVmcOutputs = 64;
// HumanBodyBones has 55 bones; each may be named once.
constexpr std::size_t kMaxVmcBones = 55;

bool is_avatar_field(const std::string& key) {
  return std::find(kAvatarFields.begin(), kAvatarFields.end(), key) != kAvatarFields.end();
}

// nlohmann's get<int>() narrows modulo 2^32 (2^32 + 5 reads as 5), so an
// integer field is read as unsigned 64-bit and range-checked before it is
// narrowed. JSON integers beyond 2^64 - 1 parse as floats and fail the check.
std::optional<uint64_t> unsigned_in_range(const json& value, uint64_t lowest, uint64_t highest) {
  if (!value.is_number_unsigned()) return std::nullopt;
  const auto n = value.get<uint64_t>();
  if (n < lowest || n > highest) return std::nullopt;
  return n;
}

}  // namespace

tl::expected<SceneFile, SceneError> parse_scene(const std::string& text, const std::string& path) {
  const json doc = json::parse(text, nullptr, false);
  if (doc.is_discarded()) return Unexpected({path + ": not valid JSON"});
  if (!doc.is_object() || !doc.contains("avatars") || !doc["avatars"].is_array())
    return Unexpected({path + ": expected an object with an \"avatars\" array"});
  const std::filesystem::path dir = std::filesystem::path(path).parent_path();
  SceneFile file;
  for (const auto& field : doc.items())
    if (field.key() != "avatars" && field.key() != "vmc_out")
      file.warnings.push_back(fmt::format("{}: unknown field \"{}\" ignored", path, field.key()));
  if (doc.contains("vmc_out")) {
    const json& v = doc["vmc_out"];
    if (!v.is_array() || v.size() > kMaxSceneVmcOutputs)
      return Unexpected({fmt::format("{}: field \"vmc_out\" must be an array of at most {} \"HOST[:PORT][@AVATAR]\" strings",
                                     path, kMaxSceneVmcOutputs)});
    for (const json& t : v) {
      auto target = t.is_string() ? parse_vmc_target(t.get<std::string>())
                                  : tl::expected<VmcTarget, std::string>(tl::unexpect, "not a string");
      if (!target) return Unexpected({fmt::format("{}: field \"vmc_out\": {}", path, target.error())});
      file.vmc_out.push_back(std::move(*target));
    }
  }
  std::vector<AvatarSpec>& out = file.avatars;
  std::set<std::string> names;
  for (std::size_t i = 0; i < doc["avatars"].size(); ++i) {
    const json& a = doc["avatars"][i];
    const std::string where = fmt::format("{}: avatar {}", path, i);
    if (!a.is_object()) return Unexpected({where + ": must be an object"});
    AvatarSpec s;
    auto field_error = [&](const char* field, const std::string& want) {
      return Unexpected({fmt::format("{}{}: field \"{}\" must be {}", where,
                                     s.name.empty() ? "" : " \"" + s.name + "\"", field, want)});
    };
    if (!a.contains("name") || !a["name"].is_string() || a["name"].get<std::string>().empty())
      return Unexpected({where + ": field \"name\" must be a non-empty string"});
    s.name = a["name"];
    if (s.name.size() > 255) return field_error("name", "at most 255 bytes");
    if (!names.insert(s.name).second) return Unexpected({fmt::format("{} \"{}\": duplicate name", where, s.name)});
    for (const auto& field : a.items())
      if (!is_avatar_field(field.key()))
        file.warnings.push_back(fmt::format("{} \"{}\": unknown field \"{}\" ignored", where, s.name, field.key()));
    if (!a.contains("file") || !a["file"].is_string()) return field_error("file", "a path, \"builtin:demo\" or \"builtin:random\"");
    s.file = a["file"];
    if (s.file.rfind("builtin:", 0) != 0 && std::filesystem::path(s.file).is_relative()) s.file = (dir / s.file).string();
    if (s.file.rfind("builtin:", 0) == 0 && s.file != kBuiltinDemo && s.file != kBuiltinRandom)
      return field_error("file", "\"builtin:demo\" or \"builtin:random\" when builtin");
    if (a.contains("skin")) {
      constexpr auto kMaxSkin = uint64_t(std::numeric_limits<int>::max());
      const auto skin = unsigned_in_range(a["skin"], 0, kMaxSkin);
      if (!skin) return field_error("skin", fmt::format("an integer in 0..{}", kMaxSkin));
      s.skin = int(*skin);
    }
    if (a.contains("clip")) {
      if (a["clip"].is_string()) s.clip = a["clip"];
      else if (a["clip"].is_number_unsigned()) s.clip = std::to_string(a["clip"].get<uint64_t>());
      else return field_error("clip", "a clip name or index");
    }
    if (a.contains("rate")) {
      if (!a["rate"].is_number() || std::fabs(a["rate"].get<double>()) > 1000) return field_error("rate", "a number in -1000..1000");
      s.rate = a["rate"];
    }
    if (a.contains("wrap")) {
      if (a["wrap"] == "loop") s.wrap = anim::WrapMode::kLoop;
      else if (a["wrap"] == "clamp") s.wrap = anim::WrapMode::kClamp;
      else return field_error("wrap", "\"loop\" or \"clamp\"");
    }
    if (a.contains("phase")) {
      if (!a["phase"].is_number()) return field_error("phase", "a number of seconds");
      s.phase = a["phase"];
    }
    if (a.contains("root_motion")) {
      const json& m = a["root_motion"];
      const auto mode = m.is_string() ? anim::parse_root_motion_mode(m.get<std::string>()) : std::nullopt;
      if (!mode) return field_error("root_motion", "\"off\", \"in_place\" or \"apply\"");
      s.root_motion = *mode;
    }
    if (a.contains("joints")) {
      const auto joints = unsigned_in_range(a["joints"], 1, kMaxRandomJoints);
      if (!joints) return field_error("joints", fmt::format("an integer in 1..{}", kMaxRandomJoints));
      s.joints = int(*joints);
    }
    if (a.contains("seed")) {
      if (!a["seed"].is_number_unsigned()) return field_error("seed", "a non-negative integer");
      s.seed = a["seed"].get<uint64_t>();
    }
    if (a.contains("lod")) {
      const json& l = a["lod"];
      if (l == "auto") s.lod = proto::kLodAuto;
      else if (l.is_number_unsigned() && proto::is_lod_rate(l.get<uint64_t>())) s.lod = uint8_t(l.get<uint64_t>());
      else return field_error("lod", "1, 2, 4 or \"auto\"");
    }
    if (a.contains("priority")) {
      const json& p = a["priority"];
      // Unsigned first: a huge unsigned value read as int64 would wrap negative.
      const bool in_range = p.is_number_unsigned() ? p.get<uint64_t>() <= uint64_t(kMaxLodPriority)
                                                   : p.is_number_integer() && p.get<int64_t>() >= -kMaxLodPriority;
      if (!in_range)
        return field_error("priority", fmt::format("an integer in -{0}..{0}", kMaxLodPriority));
      s.priority = int32_t(p.get<int64_t>());
    }
    if (a.contains("source")) {
      const json& src = a["source"];
      const std::string want =
          fmt::format("{{\"vmc\": {{\"port\": 0..65535, \"allow\": [at most {} host strings] (optional)}}}}", kMaxVmcAllowedHosts);
      if (!src.is_object() || src.size() != 1 || !src.contains("vmc") || !src["vmc"].is_object() ||
          !src["vmc"].contains("port"))
        return field_error("source", want);
      const json& vmc = src["vmc"];
      for (const auto& field : vmc.items())
        if (field.key() != "port" && field.key() != "allow") return field_error("source", want);
      const auto port = unsigned_in_range(vmc["port"], 0, 65535);
      if (!port) return field_error("source", want);
      s.vmc_in_port = uint16_t(*port);
      if (vmc.contains("allow")) {
        const json& allow = vmc["allow"];
        if (!allow.is_array() || allow.size() > kMaxVmcAllowedHosts) return field_error("source", want);
        for (const json& host : allow) {
          if (!host.is_string() || host.get<std::string>().empty()) return field_error("source", want);
          s.vmc_in_allow.push_back(host.get<std::string>());
        }
      }
    }
    if (a.contains("vmc_bones")) {
      const json& m = a["vmc_bones"];
      const char* want = "an object of glTF node name -> HumanBodyBones name strings";
      if (!m.is_object() || m.size() > kMaxVmcBones) return field_error("vmc_bones", fmt::format("{}, at most {}", want, kMaxVmcBones));
      for (const auto& entry : m.items()) {
        if (!entry.value().is_string()) return field_error("vmc_bones", want);
        s.vmc_bones[entry.key()] = entry.value().get<std::string>();
      }
    }
    if (a.contains("masks")) {
      const json& m = a["masks"];
      const std::string want = fmt::format("an object of at most {} masks, each {{\"node name\": weight in 0..1, …}} with at most {} nodes",
                                           kMaxMasks, kMaxMaskJoints);
      if (!m.is_object() || m.size() > kMaxMasks) return field_error("masks", want);
      for (const auto& mask : m.items()) {
        const json& joints = mask.value();
        if (mask.key().empty() || !joints.is_object() || joints.size() > kMaxMaskJoints) return field_error("masks", want);
        auto& out_mask = s.masks[mask.key()];
        for (const auto& j : joints.items()) {
          const json& w = j.value();
          if (!w.is_number() || !(w.get<double>() >= 0 && w.get<double>() <= 1)) return field_error("masks", want);
          out_mask[j.key()] = w.get<double>();
        }
      }
    }
    out.push_back(std::move(s));
  }
  if (out.empty()) return Unexpected({path + ": \"avatars\" is empty"});
  if (out.size() > kMaxAvatars) return Unexpected({fmt::format("{}: {} avatars (limit {})", path, out.size(), kMaxAvatars)});
  return file;
}

tl::expected<SceneFile, SceneError> read_scene_file(const std::string& path) {
  auto bytes = anim::read_regular_file(path, kMaxSceneFileBytes);
  if (!bytes) return Unexpected({bytes.error().message});
  return parse_scene(std::string(bytes->begin(), bytes->end()), path);
}

std::vector<AvatarSpec> demo_scene(int count) {
  std::vector<AvatarSpec> out;
  for (int i = 0; i < count; ++i) {
    AvatarSpec s;
    s.name = "demo-" + std::to_string(i);
    s.file = kBuiltinDemo;
    s.phase = count > 0 ? double(i) / count : 0;  // the walk lasts 1 s
    out.push_back(s);
  }
  return out;
}

namespace {

// The demo avatar's masks: the spine and everything above it, and the rest
// of the body (hips and legs; the helper root is in neither).
const std::map<std::string, std::map<std::string, double>>& demo_masks() {
  static const std::map<std::string, std::map<std::string, double>> masks = {
      {"upper_body", {{"spine", 1.0}}}, {"lower_body", {{"hips", 1.0}, {"spine", 0.0}}}};
  return masks;
}

// Per node, parents first: a named node takes its weight, any other its
// parent's (0 under a root), so each name covers its subtree.
tl::expected<std::vector<float>, std::string> resolve_mask(const anim::Skeleton& s, const std::map<std::string, double>& joints) {
  std::vector<float> weights(s.node_count(), 0.0f);
  std::vector<bool> named(s.node_count(), false);
  for (const auto& [joint, weight] : joints) {
    const auto it = std::find(s.node_names.begin(), s.node_names.end(), joint);
    if (it == s.node_names.end()) return tl::unexpected(fmt::format("no node \"{}\" in skin \"{}\"", joint, s.skin_name));
    const std::size_t n = std::size_t(it - s.node_names.begin());
    weights[n] = float(weight);
    named[n] = true;
  }
  for (std::size_t n = 0; n < s.node_count(); ++n)
    if (!named[n]) weights[n] = s.parents[n] >= 0 ? weights[s.parents[n]] : 0.0f;
  return weights;
}

}  // namespace

tl::expected<LoadedAvatar, SceneError> load_avatar(const AvatarSpec& s, std::shared_ptr<const anim::GltfAsset> asset, Glb glb) {
  if (s.skin < 0 || std::size_t(s.skin) >= asset->skins.size())
    return Unexpected({fmt::format("avatar \"{}\": field \"skin\": {} has {} skins", s.name, s.file, asset->skins.size())});
  const auto& clips = asset->skins[s.skin].clips;
  int clip = 0;
  if (!clips.empty()) {
    clip = anim::find_clip(*asset, s.clip);
    if (clip < 0) return Unexpected({fmt::format("avatar \"{}\": field \"clip\": {} has no clip \"{}\"", s.name, s.file, s.clip)});
  }
  const std::string source = s.file == kBuiltinDemo ? "demo.glb"
                             : s.file == kBuiltinRandom ? fmt::format("random-{}-{}.glb", s.joints, s.seed)
                                                        : std::filesystem::path(s.file).filename().string();
  auto masks = s.masks;
  if (s.file == kBuiltinDemo) masks.insert(demo_masks().begin(), demo_masks().end());  // keeps the scene's own
  std::vector<NamedMask> resolved;
  for (const auto& [name, joints] : masks) {
    auto weights = resolve_mask(asset->skins[s.skin].skeleton, joints);
    if (!weights) return Unexpected({fmt::format("avatar \"{}\": field \"masks\": mask \"{}\": {}", s.name, name, weights.error())});
    resolved.push_back({name, std::move(*weights)});
  }
  return LoadedAvatar{s, std::move(asset), clip, source, std::move(resolved), std::move(glb)};
}

std::string import_key(const AvatarSpec& spec, const std::filesystem::path& resolved) {
  if (spec.file == kBuiltinRandom) return fmt::format("{} joints={} seed={}", spec.file, spec.joints, spec.seed);
  if (spec.file == kBuiltinDemo) return spec.file;
  if (!resolved.empty()) return resolved.string();
  std::error_code ec;
  const std::filesystem::path canonical = std::filesystem::weakly_canonical(spec.file, ec);
  return ec ? spec.file : canonical.string();
}

std::optional<BuiltinGlb> builtin_glb(const AvatarSpec& spec) {
  if (spec.file == kBuiltinDemo) return BuiltinGlb{anim::write_glb(anim::make_demo_humanoid()), "demo.glb"};
  if (spec.file == kBuiltinRandom) return BuiltinGlb{anim::write_glb(anim::make_random_rig(spec.joints, spec.seed)), "random.glb"};
  return std::nullopt;
}

tl::expected<std::vector<LoadedAvatar>, SceneError> load_scene(const std::vector<AvatarSpec>& specs) {
  struct Import {
    std::shared_ptr<const anim::GltfAsset> asset;
    Glb glb;
  };
  // By the file as the scene names it (a builtin with its parameters), not
  // by import_key: two links to one .gltf may find their buffers in
  // different folders. (The ImportCache compares bytes, so the links
  // sharing a key there is harmless.)
  std::map<std::string, Import> imports;
  std::vector<LoadedAvatar> out;
  for (const AvatarSpec& s : specs) {
    Import& import = imports[s.file == kBuiltinRandom ? import_key(s) : s.file];
    if (!import.asset) {
      auto builtin = builtin_glb(s);
      tl::expected<std::vector<uint8_t>, anim::ImportError> glb;
      if (builtin) glb = std::move(builtin->glb);
      else glb = anim::read_as_glb(s.file);
      if (!glb) return Unexpected({fmt::format("avatar \"{}\": {}", s.name, glb.error().message)});
      // The GLB kept is what is parsed: every buffer packed in, no second
      // read of them (the folder confines what else the file names, as
      // import_gltf_file does).
      auto imported = builtin ? anim::import_gltf_memory(*glb, builtin->import_name)
                              : anim::import_gltf_memory(*glb, s.file, std::filesystem::path(s.file).parent_path().string());
      if (!imported) return Unexpected({fmt::format("avatar \"{}\": {}", s.name, imported.error().message)});
      import = {std::make_shared<const anim::GltfAsset>(std::move(*imported)),
                std::make_shared<const std::vector<uint8_t>>(std::move(*glb))};
    }
    auto loaded = load_avatar(s, import.asset, import.glb);
    if (!loaded) return Unexpected(loaded.error());
    out.push_back(std::move(*loaded));
  }
  return out;
}

}  // namespace posecast::server
