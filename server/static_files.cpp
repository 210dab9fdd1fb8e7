#include "server/static_files.h"

#include <algorithm>
#include <array>
#include <utility>
#include <vector>

#include <fmt/format.h>

namespace posecast::server {

namespace fs = std::filesystem;

namespace {

// Folders of the web root that hold no viewer files.
constexpr std::array<std::string_view, 4> kNotServed = {"test", "bench", "browser-test", "node_modules"};
// What of the npm package three the viewer imports.
constexpr std::array<std::string_view, 2> kThreeFolders = {"build", "examples/jsm"};

}  // namespace

const char* content_type_of(const fs::path& p) {
  static constexpr std::array<std::pair<std::string_view, const char*>, 9> kTypes = {{
      {".html", "text/html; charset=utf-8"},
      {".js", "text/javascript; charset=utf-8"},
      {".mjs", "text/javascript; charset=utf-8"},
      {".css", "text/css; charset=utf-8"},
      {".json", "application/json"},
      {".png", "image/png"},
      {".svg", "image/svg+xml"},
      {".glb", "model/gltf-binary"},
      {".wasm", "application/wasm"},
  }};
  const std::string ext = p.extension().string();
  for (const auto& [e, type] : kTypes)
    if (ext == e) return type;
  return nullptr;
}

std::vector<std::string> StaticFiles::scan(const fs::path& web_root) {
  files_.clear();
  std::vector<std::string> warnings;
  std::error_code ec;
  if (!fs::is_directory(web_root, ec)) {
    warnings.push_back(fmt::format("web root {} is not a folder: the viewer is not served", web_root.string()));
    return warnings;
  }
  add_tree(web_root, "/", true, warnings);
  const fs::path three = web_root / "node_modules" / "three";
  for (std::string_view sub : kThreeFolders) {
    if (fs::is_directory(three / sub, ec)) {
      add_tree(three / sub, fmt::format("/three/{}/", sub), false, warnings);
    } else {
      warnings.push_back(fmt::format("{} is missing (run `./dev setup`): the viewer cannot load three.js",
                                     (three / sub).string()));
    }
  }
  return warnings;
}

void StaticFiles::add_tree(const fs::path& dir, const std::string& url_prefix, bool viewer_root,
                           std::vector<std::string>& warnings) {
  std::error_code ec;
  fs::recursive_directory_iterator it(dir, fs::directory_options::none, ec), end;
  for (; !ec && it != end; it.increment(ec)) {
    const fs::path rel = it->path().lexically_relative(dir);
    const std::string first = rel.begin()->string();
    if (it->path().filename().string().starts_with('.') ||
        (viewer_root && it.depth() == 0 && it->is_directory() &&
         std::find(kNotServed.begin(), kNotServed.end(), first) != kNotServed.end())) {
      if (it->is_directory()) it.disable_recursion_pending();
      continue;
    }
    if (!it->is_regular_file(ec)) continue;
    const char* type = content_type_of(it->path());
    if (!type || (viewer_root && rel.filename() == "package.json") || rel.filename() == "package-lock.json") continue;
    if (it->file_size(ec) > kMaxStaticFileBytes) {
      warnings.push_back(fmt::format("{}: over {} bytes, not served", it->path().string(), kMaxStaticFileBytes));
      continue;
    }
    files_.insert_or_assign(url_prefix + rel.generic_string(), StaticFile{it->path(), type});
  }
  if (ec) warnings.push_back(fmt::format("{}: {}", dir.string(), ec.message()));
}

const StaticFile* StaticFiles::find(std::string_view url_path) const {
  if (url_path == "/") url_path = "/index.html";
  const auto it = files_.find(url_path);
  return it == files_.end() ? nullptr : &it->second;
}

}  // namespace posecast::server
