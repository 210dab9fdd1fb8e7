#pragma once
// StaticFiles: the browser viewer's files, GET / and GET /<file>. The table
// of servable files is made once, at start, by walking the web root: a URL
// is only ever a key into it, so no path from a request reaches the file
// system. Served: the viewer's own files (not its tests, benchmarks or
// node_modules) and, under /three/, three.js's build/ and examples/jsm/.
#include <cstdint>
#include <filesystem>
#include <map>
#include <optional>
#include <string>
#include <string_view>
#include <vector>

namespace posecast::server {

// A file above this size is left out of the table (with a warning).
inline constexpr std::uintmax_t kMaxStaticFileBytes = 16u << 20;

struct StaticFile {
  std::filesystem::path path;
  const char* content_type;
};

class StaticFiles {
 public:
  StaticFiles() = default;
  // Walks `web_root`; returns warnings (files skipped), for the log.
  std::vector<std::string> scan(const std::filesystem::path& web_root);
  // "/" is "/index.html".
  const StaticFile* find(std::string_view url_path) const;
  std::size_t size() const { return files_.size(); }

 private:
  void add_tree(const std::filesystem::path& dir, const std::string& url_prefix, bool viewer_root,
                std::vector<std::string>& warnings);
  std::map<std::string, StaticFile, std::less<>> files_;
};

// Content type by extension; nullptr for a type the viewer never serves.
const char* content_type_of(const std::filesystem::path& p);

}  // namespace posecast::server
