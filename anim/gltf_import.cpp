#include "anim/gltf_import.h"

#include <algorithm>
#include <cctype>
#include <cmath>
#include <cstring>
#include <filesystem>
#include <limits>
#include <map>
#include <optional>
#include <sstream>

#include <fmt/format.h>
#include <tiny_gltf.h>

#include "anim/file_read.h"
#include "anim/limits.h"

namespace posecast::anim {

namespace {

using Unexpected = tl::unexpected<ImportError>;

// RFC 3986 3.1: a scheme is a letter, then letters, digits, '+', '-' or '.',
// then ':' before any '/'.
std::optional<std::string> url_scheme(const std::string& uri) {
  const std::size_t colon = uri.find(':');
  if (colon == std::string::npos || colon == 0 || uri.find('/') < colon) return std::nullopt;
  const auto scheme_char = [](char c) {
    return std::isalnum(static_cast<unsigned char>(c)) || c == '+' || c == '-' || c == '.';
  };
  if (!std::isalpha(static_cast<unsigned char>(uri[0])) ||
      !std::all_of(uri.begin(), uri.begin() + std::ptrdiff_t(colon), scheme_char))
    return std::nullopt;
  return uri.substr(0, colon);
}

// Confines external URIs (buffers, images) to the glTF file's own folder and
// caps what they read. tinygltf percent-decodes a URI, joins it to the base
// folder and, failing that, to the working directory, then calls these
// callbacks: they are the one place it touches files, so no spelling of a URI
// gets past them. A refused URI fails the whole import, also for an image
// tinygltf would only warn about.
class AssetFolder {
 public:
  explicit AssetFolder(const std::string& base_dir)
      : prefix_(base_dir.ends_with('/') ? base_dir : base_dir + "/"),
        root_(std::filesystem::weakly_canonical(std::filesystem::absolute(base_dir))) {}
  AssetFolder(const AssetFolder&) = delete;
  AssetFolder& operator=(const AssetFolder&) = delete;

  tinygltf::FsCallbacks callbacks() {
    return {&AssetFolder::file_exists, &AssetFolder::expand_path, &AssetFolder::read_file, &AssetFolder::write_file,
            this};
  }
  // Why the first refused URI was refused, naming it.
  const std::optional<std::string>& refusal() const { return refusal_; }

 private:
  static bool file_exists(const std::string& path, void* self) {
    auto& folder = *static_cast<AssetFolder*>(self);
    const auto uri = folder.uri_of(path);
    if (!uri) return false;  // the working-directory fallback: never allowed
    const auto resolved = folder.resolve(*uri);
    if (!resolved) return folder.refuse(*uri, resolved.error());
    const auto checked = check_regular_file(resolved->string(), folder.budget_left());
    if (!checked && checked.error().kind != FileReadErrorKind::kNotFound)
      return folder.refuse(*uri, checked.error().message);
    return bool(checked);  // a missing file: tinygltf reports "File not found" with the URI
  }

  // The default expands `~` and `$VAR` with wordexp: a URI is not a shell word.
  static std::string expand_path(const std::string& path, void*) { return path; }

  static bool read_file(std::vector<unsigned char>* out, std::string* err, const std::string& path, void* self) {
    auto& folder = *static_cast<AssetFolder*>(self);
    const auto uri = folder.uri_of(path);
    if (!uri) return false;
    const auto resolved = folder.resolve(*uri);  // again: the tree may have changed since file_exists
    if (!resolved) return folder.refuse(*uri, resolved.error());
    auto bytes = read_regular_file(resolved->string(), folder.budget_left());
    if (!bytes) {
      if (err) *err = bytes.error().message;
      return folder.refuse(*uri, bytes.error().message);
    }
    folder.external_bytes_ += bytes->size();
    *out = std::move(*bytes);
    return true;
  }

  static bool write_file(std::string*, const std::string&, const std::vector<unsigned char>&, void*) { return false; }

  // The URI part of a path tinygltf joined to the base folder; nullopt for
  // any other path.
  std::optional<std::string> uri_of(const std::string& path) const {
    if (!path.starts_with(prefix_)) return std::nullopt;
    return path.substr(prefix_.size());
  }

  // The file a (percent-decoded) URI names, or why it is refused.
  tl::expected<std::filesystem::path, std::string> resolve(const std::string& uri) const {
    if (uri.empty()) return tl::unexpected(std::string("is empty"));
    if (uri.find('\0') != std::string::npos) return tl::unexpected(std::string("holds a NUL byte"));
    if (uri.front() == '/') return tl::unexpected(std::string("is an absolute path"));
    if (const auto scheme = url_scheme(uri)) {
      // tinygltf has already decoded the data: URIs of the types it knows.
      if (*scheme == "data")
        return tl::unexpected(std::string("is a data: URI tinygltf does not decode (it takes base64 with "
                                          "application/octet-stream, application/gltf-buffer, text/plain or an image type)"));
      return tl::unexpected(
          fmt::format("has the URL scheme \"{}:\" (only data: URIs and relative paths are read)", *scheme));
    }
    const std::filesystem::path relative(uri);
    for (const auto& segment : relative)
      if (segment == "..") return tl::unexpected(std::string("has a \"..\" segment"));
    std::error_code ec;
    const std::filesystem::path resolved = std::filesystem::weakly_canonical(root_ / relative, ec);
    if (ec) return tl::unexpected(fmt::format("cannot be resolved: {}", ec.message()));
    // With ".." and absolute paths refused, only a symlink, followed by the
    // canonicalisation, can lead out of the folder.
    const std::filesystem::path inside = resolved.lexically_relative(root_);
    if (inside.empty() || *inside.begin() == "..")
      return tl::unexpected(fmt::format("a symlink leads outside the asset's folder {}", root_.string()));
    return resolved;
  }

  std::uint64_t budget_left() const { return kMaxExternalBytes - external_bytes_; }

  bool refuse(const std::string& uri, const std::string& why) {
    if (!refusal_) refusal_ = fmt::format("uri \"{}\" refused: {}", uri, why);
    return false;
  }

  std::string prefix_;  // the base folder as tinygltf joins it
  std::filesystem::path root_;  // the base folder, canonical
  std::uint64_t external_bytes_ = 0;
  std::optional<std::string> refusal_;
};

// Skips decoding embedded textures: we never use them and stb_image would
// dominate load time on textured samples.
bool skip_image(tinygltf::Image*, const int, std::string*, std::string*, int, int,
                const unsigned char*, int, void*) {
  return true;
}

int component_size(int component_type) {
  switch (component_type) {
    case TINYGLTF_COMPONENT_TYPE_BYTE:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: return 1;
    case TINYGLTF_COMPONENT_TYPE_SHORT:
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: return 2;
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT:
    case TINYGLTF_COMPONENT_TYPE_FLOAT: return 4;
    default: return 0;
  }
}

const char* component_name(int component_type) {
  switch (component_type) {
    case TINYGLTF_COMPONENT_TYPE_BYTE: return "BYTE";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: return "UNSIGNED_BYTE";
    case TINYGLTF_COMPONENT_TYPE_SHORT: return "SHORT";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: return "UNSIGNED_SHORT";
    case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: return "UNSIGNED_INT";
    case TINYGLTF_COMPONENT_TYPE_FLOAT: return "FLOAT";
    default: return "unknown";
  }
}

int type_components(int type) {
  switch (type) {
    case TINYGLTF_TYPE_SCALAR: return 1;
    case TINYGLTF_TYPE_VEC2: return 2;
    case TINYGLTF_TYPE_VEC3: return 3;
    case TINYGLTF_TYPE_VEC4: return 4;
    case TINYGLTF_TYPE_MAT4: return 16;
    default: return 0;
  }
}

// Which component types an accessor may use for a given purpose.
enum class Allow { kFloat, kFloatOrNormalized, kUnsignedInt };

// Reads a whole accessor as floats after checking every range the spec
// implies and tinygltf does not: indices, sparse, component type, element
// type, stride, accessor-in-bufferView and bufferView-in-buffer.
class AccessorReader {
 public:
  AccessorReader(const tinygltf::Model& m, const std::string& file) : model_(m), file_(file) {}

  tl::expected<std::vector<float>, ImportError> read(int index, int want_type, Allow allow,
                                                     const std::string& what) const {
    auto fail = [&](const std::string& why) {
      return Unexpected(ImportError{fmt::format("{}: {}: accessor {}: {}", file_, what, index, why)});
    };
    if (index < 0 || std::size_t(index) >= model_.accessors.size())
      return Unexpected(ImportError{fmt::format("{}: {}: accessor index {} out of range (file has {})",
                                                file_, what, index, model_.accessors.size())});
    const tinygltf::Accessor& a = model_.accessors[index];
    if (a.sparse.isSparse) return fail("sparse accessors are not supported");
    if (a.type != want_type)
      return fail(fmt::format("type {} where {} components are required", type_components(a.type),
                              type_components(want_type)));
    const int csize = component_size(a.componentType);
    const bool is_float = a.componentType == TINYGLTF_COMPONENT_TYPE_FLOAT;
    bool ok = false;
    switch (allow) {
      case Allow::kFloat: ok = is_float; break;
      case Allow::kFloatOrNormalized:
        ok = is_float || (a.normalized && a.componentType != TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT && csize);
        break;
      case Allow::kUnsignedInt:
        ok = a.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE ||
             a.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT ||
             a.componentType == TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT;
        break;
    }
    if (!ok)
      return fail(fmt::format("unsupported component type {}{}", component_name(a.componentType),
                              a.normalized ? " (normalized)" : ""));
    if (a.count == 0) return fail("count is 0");
    const int ncomp = type_components(a.type);
    const std::size_t elem = std::size_t(ncomp) * csize;
    std::vector<float> out;
    if (a.count > (std::size_t(1) << 28)) return fail("count is implausibly large");
    if (a.bufferView < 0) {  // spec: no bufferView means all zeros
      out.assign(a.count * ncomp, 0.0f);
      return out;
    }
    if (std::size_t(a.bufferView) >= model_.bufferViews.size())
      return fail(fmt::format("bufferView {} out of range (file has {})", a.bufferView,
                              model_.bufferViews.size()));
    const tinygltf::BufferView& bv = model_.bufferViews[a.bufferView];
    if (bv.buffer < 0 || std::size_t(bv.buffer) >= model_.buffers.size())
      return fail(fmt::format("bufferView {}: buffer {} out of range", a.bufferView, bv.buffer));
    const std::vector<unsigned char>& buf = model_.buffers[bv.buffer].data;
    if (bv.byteOffset > buf.size() || bv.byteLength > buf.size() - bv.byteOffset)
      return fail(fmt::format("bufferView {}: bytes [{}, {}) exceed buffer {} ({} bytes)", a.bufferView,
                              bv.byteOffset, bv.byteOffset + bv.byteLength, bv.buffer, buf.size()));
    const std::size_t stride = bv.byteStride ? bv.byteStride : elem;
    if (stride < elem) return fail(fmt::format("byteStride {} is smaller than the element ({} bytes)", stride, elem));
    if (a.byteOffset % std::size_t(csize) != 0 || (bv.byteOffset + a.byteOffset) % std::size_t(csize) != 0)
      return fail("misaligned byteOffset");
    const std::size_t need = a.byteOffset + stride * (a.count - 1) + elem;
    if (a.byteOffset > bv.byteLength || need > bv.byteLength)
      return fail(fmt::format("needs {} bytes of bufferView {}, which has {}", need, a.bufferView, bv.byteLength));
    out.resize(a.count * ncomp);
    const unsigned char* base = buf.data() + bv.byteOffset + a.byteOffset;
    for (std::size_t i = 0; i < a.count; ++i) {
      const unsigned char* p = base + i * stride;
      for (int c = 0; c < ncomp; ++c) {
        const float v = component(p + std::size_t(c) * csize, a.componentType, a.normalized);
        if (!std::isfinite(v)) return fail(fmt::format("element {} holds a NaN or infinite value", i));
        out[i * ncomp + c] = v;
      }
    }
    return out;
  }

  std::size_t count(int index) const { return model_.accessors[index].count; }

 private:
  // Little-endian loads; normalised integers per the glTF spec (3.11).
  static float component(const unsigned char* p, int type, bool normalized) {
    switch (type) {
      case TINYGLTF_COMPONENT_TYPE_FLOAT: { float f; std::memcpy(&f, p, 4); return f; }
      case TINYGLTF_COMPONENT_TYPE_BYTE: {
        const auto v = static_cast<int8_t>(p[0]);
        return normalized ? std::max(v / 127.0f, -1.0f) : float(v);
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_BYTE: return normalized ? p[0] / 255.0f : float(p[0]);
      case TINYGLTF_COMPONENT_TYPE_SHORT: {
        int16_t v; std::memcpy(&v, p, 2);
        return normalized ? std::max(v / 32767.0f, -1.0f) : float(v);
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_SHORT: {
        uint16_t v; std::memcpy(&v, p, 2);
        return normalized ? v / 65535.0f : float(v);
      }
      case TINYGLTF_COMPONENT_TYPE_UNSIGNED_INT: { uint32_t v; std::memcpy(&v, p, 4); return float(v); }
    }
    return 0;
  }

  const tinygltf::Model& model_;
  const std::string& file_;
};

class Importer {
 public:
  Importer(const tinygltf::Model& m, std::string file) : model_(m), file_(std::move(file)), reader_(m, file_) {}

  tl::expected<GltfAsset, ImportError> run() {
    GltfAsset asset;
    asset.path = file_;
    if (auto r = build_parents(); !r) return Unexpected(r.error());
    if (auto r = build_rest_poses(); !r) return Unexpected(r.error());
    if (model_.skins.empty()) return error("the file has no skin");
    read_vrm_humanoid();
    for (const auto& anim : model_.animations) asset.clip_names.push_back(anim.name);
    for (std::size_t s = 0; s < model_.skins.size(); ++s) {
      auto skin = import_skin(int(s));
      if (!skin) return Unexpected(skin.error());
      asset.skins.push_back(std::move(*skin));
    }
    asset.warnings = std::move(warnings_);
    return asset;
  }

 private:
  template <typename... Args>
  Unexpected error(fmt::format_string<Args...> f, Args&&... args) const {
    return Unexpected(ImportError{file_ + ": " + fmt::format(f, std::forward<Args>(args)...)});
  }

  tl::expected<void, ImportError> build_parents() {
    const std::size_t n = model_.nodes.size();
    parent_.assign(n, -1);
    for (std::size_t i = 0; i < n; ++i) {
      for (int c : model_.nodes[i].children) {
        if (c < 0 || std::size_t(c) >= n)
          return error("node {}: child index {} out of range (file has {} nodes)", i, c, n);
        if (std::size_t(c) == i) return error("node {} is its own child (cycle)", i);
        if (parent_[c] != -1) return error("node {} has two parents ({} and {})", c, parent_[c], i);
        parent_[c] = int(i);
      }
    }
    for (std::size_t i = 0; i < n; ++i) {  // every upward walk must end within n steps
      int p = int(i);
      for (std::size_t steps = 0; p != -1; ++steps) {
        if (steps > n) return error("node hierarchy has a cycle through node {}", i);
        p = parent_[p];
      }
    }
    return {};
  }

  tl::expected<void, ImportError> build_rest_poses() {
    rest_.resize(model_.nodes.size());
    for (std::size_t i = 0; i < model_.nodes.size(); ++i) {
      const tinygltf::Node& node = model_.nodes[i];
      Transform t;
      auto finite = [](const std::vector<double>& v) {
        return std::all_of(v.begin(), v.end(), [](double d) { return std::isfinite(d); });
      };
      if (!finite(node.matrix) || !finite(node.translation) || !finite(node.rotation) || !finite(node.scale))
        return error("node {} \"{}\": NaN or infinite transform", i, node.name);
      if (node.matrix.size() == 16) {
        float m[16];
        for (int k = 0; k < 16; ++k) m[k] = float(node.matrix[k]);
        t = decompose(from_column_major(m));
      } else if (!node.matrix.empty()) {
        return error("node {} \"{}\": matrix has {} elements, 16 required", i, node.name, node.matrix.size());
      } else {
        if (node.translation.size() == 3)
          t.translation = {float(node.translation[0]), float(node.translation[1]), float(node.translation[2])};
        if (node.rotation.size() == 4) {
          Quat q{float(node.rotation[0]), float(node.rotation[1]), float(node.rotation[2]), float(node.rotation[3])};
          if (!(length(q) > 1e-6f)) return error("node {} \"{}\": zero rotation quaternion", i, node.name);
          t.rotation = normalize(q);
        }
        if (node.scale.size() == 3) t.scale = {float(node.scale[0]), float(node.scale[1]), float(node.scale[2])};
      }
      rest_[i] = t;
    }
    return {};
  }

  // The VRM humanoid extension: VRMC_vrm (1.0) humanoid.humanBones =
  // {"hips": {"node": N}, …}, or VRM (0.x) humanoid.humanBones =
  // [{"bone": "hips", "node": N}, …]. Whatever is malformed is a warning that
  // drops that bone (or the whole declaration), never the file: the avatar
  // plays without it, only the VMC bone map loses its best source. Value's
  // Get() asserts on the wrong type, so every type is checked first.
  void read_vrm_humanoid() {
    const auto v1 = model_.extensions.find("VRMC_vrm");
    const auto v0 = model_.extensions.find("VRM");
    if (v1 == model_.extensions.end() && v0 == model_.extensions.end()) return;
    const bool is_v1 = v1 != model_.extensions.end();
    const char* ext = is_v1 ? "VRMC_vrm" : "VRM";
    if (is_v1 && v0 != model_.extensions.end())
      add_warning("both VRMC_vrm and VRM extensions: the humanoid is read from VRMC_vrm (VRM 1.0)");
    auto ignore = [&](std::string_view why) { add_warning(fmt::format("{} humanoid ignored: {}", ext, why)); };
    const tinygltf::Value& root = (is_v1 ? v1 : v0)->second;
    if (!root.IsObject() || !root.Has("humanoid") || !root.Get("humanoid").IsObject()) return ignore("no humanoid object");
    const tinygltf::Value& humanoid = root.Get("humanoid");
    if (!humanoid.Has("humanBones")) return ignore("no humanBones");
    const tinygltf::Value& bones = humanoid.Get("humanBones");
    // (name, its node value or null) in file order (1.0: key order).
    std::vector<std::pair<std::string, const tinygltf::Value*>> entries;
    if (is_v1) {
      if (!bones.IsObject()) return ignore("humanBones is not an object");
      for (const std::string& key : bones.Keys()) {
        const tinygltf::Value& b = bones.Get(key);
        entries.emplace_back(key, b.IsObject() && b.Has("node") ? &b.Get("node") : nullptr);
      }
    } else {
      if (!bones.IsArray()) return ignore("humanBones is not an array");
      for (std::size_t i = 0; i < bones.ArrayLen(); ++i) {
        const tinygltf::Value& b = bones.Get(int(i));
        if (!b.IsObject() || !b.Has("bone") || !b.Get("bone").IsString()) {
          add_warning(fmt::format("VRM humanoid humanBones[{}]: no \"bone\" string; skipped", i));
          continue;
        }
        entries.emplace_back(b.Get("bone").Get<std::string>(), b.Has("node") ? &b.Get("node") : nullptr);
      }
    }
    if (entries.size() > kMaxHumanoidBones)
      return ignore(fmt::format("{} bones (limit {})", entries.size(), kMaxHumanoidBones));
    std::vector<int> bone_on_node(model_.nodes.size(), -1);
    for (const auto& entry : entries) {
      // Not a structured binding: clang 14 (the fuzz build) cannot capture one in the lambda below.
      const std::string& name = entry.first;
      const auto* node = entry.second;
      const std::string where = fmt::format("{} humanoid bone \"{}\"", ext, name);
      if (node == nullptr || !node->IsInt()) {
        add_warning(where + ": no integer \"node\"; skipped");
        continue;
      }
      const int n = node->Get<int>();
      if (n < 0 || std::size_t(n) >= model_.nodes.size()) {
        add_warning(fmt::format("{}: node {} out of range (file has {} nodes); skipped", where, n, model_.nodes.size()));
        continue;
      }
      const auto same_name = std::find_if(humanoid_.begin(), humanoid_.end(), [&](const auto& b) { return b.first == name; });
      if (same_name != humanoid_.end()) {
        add_warning(fmt::format("{}: listed twice (nodes {} and {}); the first is kept", where, same_name->second, n));
        continue;
      }
      if (bone_on_node[n] >= 0) {
        add_warning(fmt::format("{}: node {} is already bone \"{}\"; skipped", where, n, humanoid_[bone_on_node[n]].first));
        continue;
      }
      bone_on_node[n] = int(humanoid_.size());
      humanoid_.emplace_back(name, n);
    }
    humanoid_extension_ = is_v1 ? HumanoidExtension::kVrm1 : HumanoidExtension::kVrm0;
  }

  int root_of(int node) const {
    while (parent_[node] != -1) node = parent_[node];
    return node;
  }

  tl::expected<SkinAsset, ImportError> import_skin(int s) {
    const tinygltf::Skin& skin = model_.skins[s];
    const std::size_t n = model_.nodes.size();
    if (skin.joints.empty()) return error("skin {}: no joints", s);
    if (skin.joints.size() > kMaxNodes) return error("skin {}: {} joints (limit {})", s, skin.joints.size(), kMaxNodes);
    std::vector<int> joint_of_node(n, -1);
    for (std::size_t j = 0; j < skin.joints.size(); ++j) {
      const int node = skin.joints[j];
      if (node < 0 || std::size_t(node) >= n)
        return error("skin {}: joint {} refers to node {} (file has {} nodes)", s, j, node, n);
      if (joint_of_node[node] != -1) return error("skin {}: node {} is listed twice as a joint", s, node);
      joint_of_node[node] = int(j);
    }
    const int root = root_of(skin.joints[0]);
    for (int node : skin.joints)
      if (root_of(node) != root)
        return error("skin {}: joints have no common root (node {} and node {} are in different trees)", s,
                     skin.joints[0], node);
    if (skin.skeleton >= 0) {
      if (std::size_t(skin.skeleton) >= n) return error("skin {}: skeleton node {} out of range", s, skin.skeleton);
      for (int node : skin.joints) {
        int p = node;
        while (p != -1 && p != skin.skeleton) p = parent_[p];
        if (p == -1) return error("skin {}: skeleton node {} is not an ancestor of joint node {}", s, skin.skeleton, node);
      }
    }
    // Evaluated set: joints plus every ancestor up to the scene root.
    std::vector<char> in_set(n, 0);
    for (int node : skin.joints)
      for (int p = node; p != -1 && !in_set[p]; p = parent_[p]) in_set[p] = 1;
    const auto set_size = std::size_t(std::count(in_set.begin(), in_set.end(), 1));
    if (set_size > kMaxNodes) return error("skin {}: {} evaluated nodes (limit {})", s, set_size, kMaxNodes);

    SkinAsset out;
    Skeleton& sk = out.skeleton;
    sk.skin_name = skin.name;
    std::vector<int> eval_index(n, -1);
    // Depth-first pre-order from the root: parents before children, siblings in file order.
    std::vector<int> stack{root};
    while (!stack.empty()) {
      const int node = stack.back();
      stack.pop_back();
      eval_index[node] = int(sk.parents.size());
      sk.parents.push_back(int16_t(parent_[node] == -1 ? -1 : eval_index[parent_[node]]));
      sk.gltf_nodes.push_back(node);
      sk.node_joint.push_back(joint_of_node[node]);
      sk.node_names.push_back(model_.nodes[node].name);
      sk.rest_pose.push_back(rest_[node]);
      const auto& ch = model_.nodes[node].children;
      for (auto it = ch.rbegin(); it != ch.rend(); ++it)
        if (in_set[*it]) stack.push_back(*it);
    }
    sk.joint_nodes.resize(skin.joints.size());
    for (std::size_t j = 0; j < skin.joints.size(); ++j) sk.joint_nodes[j] = eval_index[skin.joints[j]];
    sk.humanoid_extension = humanoid_extension_;
    for (const auto& [name, node] : humanoid_)
      if (eval_index[node] >= 0) sk.humanoid_bones.push_back({name, eval_index[node]});

    sk.inverse_binds.assign(skin.joints.size(), Mat34{});
    if (skin.inverseBindMatrices >= 0) {
      auto ibm = reader_.read(skin.inverseBindMatrices, TINYGLTF_TYPE_MAT4, Allow::kFloat,
                              fmt::format("skin {} inverseBindMatrices", s));
      if (!ibm) return Unexpected(ibm.error());
      if (ibm->size() != skin.joints.size() * 16)
        return error("skin {}: inverseBindMatrices has {} matrices for {} joints", s, ibm->size() / 16,
                     skin.joints.size());
      for (std::size_t j = 0; j < skin.joints.size(); ++j) {
        const float* m = ibm->data() + j * 16;
        if (std::fabs(m[3]) > 1e-3f || std::fabs(m[7]) > 1e-3f || std::fabs(m[11]) > 1e-3f ||
            std::fabs(m[15] - 1) > 1e-3f)
          return error("skin {}: inverse bind matrix {} is not affine (last row must be 0 0 0 1)", s, j);
        sk.inverse_binds[j] = from_column_major(m);
      }
    }
    for (std::size_t a = 0; a < model_.animations.size(); ++a) {
      auto clip = import_clip(int(a), sk, eval_index);
      if (!clip) return Unexpected(clip.error());
      out.clips.push_back(std::move(*clip));
    }
    auto mesh = import_mesh(s, skin.joints.size());
    if (!mesh) return Unexpected(mesh.error());
    out.mesh = std::move(*mesh);
    return out;
  }

  tl::expected<Clip, ImportError> import_clip(int a, const Skeleton& sk, const std::vector<int>& eval_index) {
    const tinygltf::Animation& anim = model_.animations[a];
    std::vector<RawNodeChannels> channels(sk.node_count());
    std::map<std::pair<int, std::string>, int> seen;
    float duration = 0;
    for (std::size_t c = 0; c < anim.channels.size(); ++c) {
      const tinygltf::AnimationChannel& ch = anim.channels[c];
      const std::string where = fmt::format("animation {} \"{}\" channel {}", a, anim.name, c);
      if (ch.sampler < 0 || std::size_t(ch.sampler) >= anim.samplers.size())
        return error("{}: sampler index {} out of range ({} samplers)", where, ch.sampler, anim.samplers.size());
      if (ch.target_node < 0 || std::size_t(ch.target_node) >= model_.nodes.size())
        return error("{}: target node {} out of range (file has {} nodes)", where, ch.target_node, model_.nodes.size());
      const bool trs = ch.target_path == "translation" || ch.target_path == "rotation" || ch.target_path == "scale";
      if (!trs) {
        if (ch.target_path == "weights") {
          add_warning(fmt::format("{}: morph-weight channel skipped", where));
        } else {
          add_warning(fmt::format("{}: unsupported target path \"{}\" skipped", where, ch.target_path));
        }
        continue;
      }
      if (!seen.emplace(std::make_pair(ch.target_node, ch.target_path), int(c)).second)
        return error("{}: node {} {} is already animated by another channel", where, ch.target_node, ch.target_path);
      const tinygltf::AnimationSampler& smp = anim.samplers[ch.sampler];
      Interpolation interp;
      if (smp.interpolation.empty() || smp.interpolation == "LINEAR") interp = Interpolation::kLinear;
      else if (smp.interpolation == "STEP") interp = Interpolation::kStep;
      else if (smp.interpolation == "CUBICSPLINE") interp = Interpolation::kCubicSpline;
      else return error("{}: unknown interpolation \"{}\"", where, smp.interpolation);

      auto times = reader_.read(smp.input, TINYGLTF_TYPE_SCALAR, Allow::kFloat, where + " input");
      if (!times) return Unexpected(times.error());
      for (std::size_t k = 1; k < times->size(); ++k)
        if (!((*times)[k] > (*times)[k - 1]))
          return error("{}: key times not strictly increasing at key {} ({} after {})", where, k, (*times)[k],
                       (*times)[k - 1]);
      if (times->front() < 0) return error("{}: negative key time {}", where, times->front());
      if (times->size() > kMaxKeysPerTrack) return error("{}: {} keys (limit {})", where, times->size(), kMaxKeysPerTrack);
      const bool is_rotation = ch.target_path == "rotation";
      auto values = reader_.read(smp.output, is_rotation ? TINYGLTF_TYPE_VEC4 : TINYGLTF_TYPE_VEC3,
                                 is_rotation ? Allow::kFloatOrNormalized : Allow::kFloat, where + " output");
      if (!values) return Unexpected(values.error());
      const std::size_t per_key = interp == Interpolation::kCubicSpline ? 3 : 1;
      const std::size_t out_count = reader_.count(smp.output);
      if (out_count != times->size() * per_key)
        return error("{}: output has {} elements for {} keys ({} expected for {})", where, out_count, times->size(),
                     times->size() * per_key, to_string(interp));
      if (is_rotation && interp != Interpolation::kCubicSpline) {
        for (std::size_t k = 0; k < times->size(); ++k) {
          const float* q = values->data() + 4 * k;
          if (!(q[0] * q[0] + q[1] * q[1] + q[2] * q[2] + q[3] * q[3] > 1e-12f))
            return error("{}: rotation key {} is a zero quaternion", where, k);
        }
      }
      duration = std::max(duration, times->back());
      const int ev = eval_index[ch.target_node];
      if (ev < 0) continue;  // a node this skin does not evaluate
      RawTrack& raw = ch.target_path == "translation" ? channels[ev].translation
                      : is_rotation                  ? channels[ev].rotation
                                                     : channels[ev].scale;
      raw.interpolation = interp;
      raw.times = std::move(*times);
      raw.values = std::move(*values);
    }
    Clip clip = build_clip(anim.name, sk.rest_pose, channels);
    clip.duration = duration;
    return clip;
  }

  // The triangles of every mesh node skinned with skin s, concatenated.
  tl::expected<std::optional<SkinnedMesh>, ImportError> import_mesh(int s, std::size_t joint_count) {
    std::optional<SkinnedMesh> mesh;
    for (std::size_t ni = 0; ni < model_.nodes.size(); ++ni) {
      const tinygltf::Node& node = model_.nodes[ni];
      if (node.skin != s || node.mesh < 0) continue;
      if (std::size_t(node.mesh) >= model_.meshes.size())
        return error("node {}: mesh index {} out of range", ni, node.mesh);
      const auto& prims = model_.meshes[node.mesh].primitives;
      for (std::size_t pi = 0; pi < prims.size(); ++pi) {
        const tinygltf::Primitive& prim = prims[pi];
        const std::string where = fmt::format("mesh {} primitive {}", node.mesh, pi);
        if (prim.mode != TINYGLTF_MODE_TRIANGLES && prim.mode != -1) continue;
        auto attr = [&](const char* name) {
          auto it = prim.attributes.find(name);
          return it == prim.attributes.end() ? -1 : it->second;
        };
        const int pos = attr("POSITION"), jnt = attr("JOINTS_0"), wgt = attr("WEIGHTS_0");
        if (pos < 0 || jnt < 0 || wgt < 0) continue;
        auto p = reader_.read(pos, TINYGLTF_TYPE_VEC3, Allow::kFloat, where + " POSITION");
        if (!p) return Unexpected(p.error());
        auto j = reader_.read(jnt, TINYGLTF_TYPE_VEC4, Allow::kUnsignedInt, where + " JOINTS_0");
        if (!j) return Unexpected(j.error());
        auto w = reader_.read(wgt, TINYGLTF_TYPE_VEC4, Allow::kFloatOrNormalized, where + " WEIGHTS_0");
        if (!w) return Unexpected(w.error());
        const std::size_t nv = p->size() / 3;
        if (j->size() != nv * 4 || w->size() != nv * 4)
          return error("{}: POSITION, JOINTS_0 and WEIGHTS_0 counts differ", where);
        std::vector<uint32_t> idx;
        if (prim.indices >= 0) {
          auto raw = reader_.read(prim.indices, TINYGLTF_TYPE_SCALAR, Allow::kUnsignedInt, where + " indices");
          if (!raw) return Unexpected(raw.error());
          for (float f : *raw) idx.push_back(uint32_t(f));
        } else {
          for (std::size_t v = 0; v < nv; ++v) idx.push_back(uint32_t(v));
        }
        if (idx.size() % 3) return error("{}: index count {} is not a multiple of 3", where, idx.size());
        if (!mesh) mesh.emplace();
        const auto base = uint32_t(mesh->positions.size());
        for (uint32_t i : idx) {
          if (i >= nv) return error("{}: index {} out of range ({} vertices)", where, i, nv);
          mesh->indices.push_back(base + i);
        }
        for (std::size_t v = 0; v < nv; ++v) {
          mesh->positions.push_back({(*p)[3 * v], (*p)[3 * v + 1], (*p)[3 * v + 2]});
          std::array<uint16_t, 4> jj{};
          std::array<float, 4> ww{};
          for (int k = 0; k < 4; ++k) {
            const float ji = (*j)[4 * v + k];
            ww[k] = (*w)[4 * v + k];
            if (ww[k] != 0 && ji >= float(joint_count))
              return error("{}: vertex {} uses joint {} (skin {} has {})", where, v, ji, s, joint_count);
            jj[k] = ji < float(joint_count) ? uint16_t(ji) : 0;
          }
          mesh->joints.push_back(jj);
          mesh->weights.push_back(ww);
        }
      }
    }
    return mesh;
  }

  void add_warning(std::string w) {
    if (std::find(warnings_.begin(), warnings_.end(), w) == warnings_.end()) warnings_.push_back(std::move(w));
  }

  const tinygltf::Model& model_;
  std::string file_;
  AccessorReader reader_;
  std::vector<int> parent_;
  std::vector<Transform> rest_;
  HumanoidExtension humanoid_extension_ = HumanoidExtension::kNone;
  std::vector<std::pair<std::string, int>> humanoid_;  // VRM bone name -> glTF node, checked
  std::vector<std::string> warnings_;
};

// Parses a glTF (.glb or .gltf) with the confined file callbacks; every
// reader of glTF bytes goes through here.
tl::expected<tinygltf::Model, ImportError> load_model(std::span<const uint8_t> bytes, const std::string& name,
                                                      const std::string& base_dir) {
  if (bytes.size() > kMaxGltfFileBytes)
    return Unexpected(ImportError{
        fmt::format("{}: {} bytes, limit {}", name, bytes.size(), format_byte_limit(kMaxGltfFileBytes))});
  const std::string dir = base_dir.empty() ? "." : base_dir;
  tinygltf::TinyGLTF loader;
  loader.SetImageLoader(skip_image, nullptr);
  AssetFolder folder(dir);
  loader.SetFsCallbacks(folder.callbacks());
  tinygltf::Model model;
  std::string err, warn;
  const bool binary = bytes.size() >= 4 && std::memcmp(bytes.data(), "glTF", 4) == 0;
  bool ok;
  if (binary) {
    ok = loader.LoadBinaryFromMemory(&model, &err, &warn, bytes.data(), unsigned(bytes.size()), dir);
  } else {
    const auto first = std::find_if(bytes.begin(), bytes.end(), [](uint8_t c) { return !std::isspace(c); });
    if (first == bytes.end() || *first != '{')
      return Unexpected(ImportError{name + ": not a glTF file (neither GLB magic nor JSON)"});
    ok = loader.LoadASCIIFromString(&model, &err, &warn, reinterpret_cast<const char*>(bytes.data()),
                                    unsigned(bytes.size()), dir);
  }
  if (folder.refusal()) return Unexpected(ImportError{name + ": " + *folder.refusal()});
  if (!ok) {
    while (!err.empty() && (err.back() == '\n' || err.back() == ' ')) err.pop_back();
    return Unexpected(ImportError{name + ": not a valid glTF file: " + (err.empty() ? warn : err)});
  }
  return model;
}

// Images are never decoded (skip_image), so a .gltf's textures cannot be
// carried over: the GLB keeps geometry, skins, animations and material factors.
void drop_textures(tinygltf::Model& m) {
  m.images.clear();
  m.textures.clear();
  m.samplers.clear();
  for (tinygltf::Material& mat : m.materials) {
    mat.pbrMetallicRoughness.baseColorTexture = {};
    mat.pbrMetallicRoughness.metallicRoughnessTexture = {};
    mat.normalTexture = {};
    mat.occlusionTexture = {};
    mat.emissiveTexture = {};
  }
}

// All buffers as one without a uri, which tinygltf writes as the GLB's BIN
// chunk: it writes any other buffer into the JSON as base64, 4/3 of its
// bytes, slow to write and to parse again (a .gltf's buffers all have a
// uri once loaded). Each buffer starts 4-byte aligned, as the components
// of its accessors need. Each view is checked against its own buffer
// first: once merged, one that ran past its buffer would read the next.
std::optional<ImportError> merge_buffers(tinygltf::Model& m, const std::string& name) {
  if (m.buffers.empty()) return std::nullopt;
  // tinygltf writes an accessor's byteOffset as an int.
  for (std::size_t i = 0; i < m.accessors.size(); ++i)
    if (m.accessors[i].byteOffset > std::size_t(std::numeric_limits<int>::max()))
      return ImportError{fmt::format("{}: accessor {}: byteOffset {} out of range", name, i, m.accessors[i].byteOffset)};
  std::vector<std::size_t> start(m.buffers.size());
  std::size_t total = 0;
  for (std::size_t i = 0; i < m.buffers.size(); ++i) {
    start[i] = (total + 3) & ~std::size_t(3);
    total = start[i] + m.buffers[i].data.size();
  }
  // On an error the model is dropped, so views may be moved as they are checked.
  for (std::size_t i = 0; i < m.bufferViews.size(); ++i) {
    tinygltf::BufferView& v = m.bufferViews[i];
    // A view of no buffer keeps its index, out of range of the one buffer
    // too (it was < 0 or >= the count, which is >= 1), for the import to refuse.
    if (v.buffer < 0 || std::size_t(v.buffer) >= m.buffers.size()) continue;
    const std::size_t size = m.buffers[std::size_t(v.buffer)].data.size();
    if (v.byteOffset > size || v.byteLength > size - v.byteOffset)
      return ImportError{fmt::format("{}: bufferView {}: byteOffset {} and byteLength {} exceed buffer {} ({} bytes)", name,
                                     i, v.byteOffset, v.byteLength, v.buffer, size)};
    v.byteOffset += start[std::size_t(v.buffer)];
    v.buffer = 0;
  }
  tinygltf::Buffer merged;
  merged.data.reserve(total);
  for (std::size_t i = 0; i < m.buffers.size(); ++i) {
    merged.data.resize(start[i]);
    merged.data.insert(merged.data.end(), m.buffers[i].data.begin(), m.buffers[i].data.end());
    std::vector<unsigned char>().swap(m.buffers[i].data);  // freed as it goes: a peak of the buffers once more, not twice
  }
  m.buffers = {std::move(merged)};
  return std::nullopt;
}

}  // namespace

tl::expected<GltfAsset, ImportError> import_gltf_memory(std::span<const uint8_t> bytes, const std::string& name,
                                                        const std::string& base_dir) {
  try {
    auto model = load_model(bytes, name, base_dir);
    if (!model) return Unexpected(model.error());
    return Importer(*model, name).run();
  } catch (const std::exception& e) {
    return Unexpected(ImportError{name + ": " + e.what()});
  }
}

tl::expected<std::vector<uint8_t>, ImportError> memory_as_glb(std::span<const uint8_t> bytes, const std::string& name,
                                                              const std::string& base_dir) {
  try {
    auto model = load_model(bytes, name, base_dir);
    if (!model) return Unexpected(model.error());
    // A GLB that carries every buffer is kept as it is; one that refers to
    // external buffers is packed as a .gltf is, so that the bytes compared
    // and parsed (server/import_cache.h) hold all that the import reads.
    const bool binary = bytes.size() >= 4 && std::memcmp(bytes.data(), "glTF", 4) == 0;
    if (binary && std::all_of(model->buffers.begin(), model->buffers.end(), [](const tinygltf::Buffer& b) { return b.uri.empty(); }))
      return std::vector<uint8_t>(bytes.begin(), bytes.end());
    drop_textures(*model);
    if (auto refused = merge_buffers(*model, name)) return Unexpected(std::move(*refused));
    std::ostringstream out;
    if (!tinygltf::TinyGLTF().WriteGltfSceneToStream(&*model, out, false, true))
      return Unexpected(ImportError{name + ": could not be written as GLB"});
    const std::string glb = std::move(out).str();
    return std::vector<uint8_t>(glb.begin(), glb.end());
  } catch (const std::exception& e) {
    return Unexpected(ImportError{name + ": " + e.what()});
  }
}

tl::expected<std::vector<uint8_t>, ImportError> read_as_glb(const std::string& path) {
  auto bytes = read_regular_file(path, kMaxGltfFileBytes);
  if (!bytes) return Unexpected(ImportError{bytes.error().message});
  return memory_as_glb(*bytes, path, std::filesystem::path(path).parent_path().string());
}

tl::expected<GltfAsset, ImportError> import_gltf_file(const std::string& path) {
  auto bytes = read_regular_file(path, kMaxGltfFileBytes);
  if (!bytes) return Unexpected(ImportError{bytes.error().message});
  return import_gltf_memory(*bytes, path, std::filesystem::path(path).parent_path().string());
}

int find_clip(const GltfAsset& asset, const std::string& key) {
  for (std::size_t i = 0; i < asset.clip_names.size(); ++i)
    if (!asset.clip_names[i].empty() && asset.clip_names[i] == key) return int(i);
  if (key.empty() || !std::all_of(key.begin(), key.end(), [](char c) { return c >= '0' && c <= '9'; })) return -1;
  if (key.size() > 6) return -1;
  const int i = std::stoi(key);
  return i < int(asset.clip_names.size()) ? i : -1;
}

}  // namespace posecast::anim
