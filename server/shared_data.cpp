#include "server/shared_data.h"

#include <system_error>

namespace posecast::server {

std::filesystem::path shared_data_dir_for(const std::filesystem::path& exe, const std::filesystem::path& source_dir) {
  const std::filesystem::path installed = exe.parent_path().parent_path() / "share" / "posecast";
  std::error_code ec;
  return std::filesystem::is_directory(installed, ec) ? installed : source_dir;
}

std::filesystem::path shared_data_dir() {
  std::error_code ec;
  // The kernel's own record of the binary, symlinks resolved (argv[0] may be a bare name found on PATH).
  const std::filesystem::path exe = std::filesystem::read_symlink("/proc/self/exe", ec);
  if (ec) return POSECAST_SOURCE_DATA_DIR;
  return shared_data_dir_for(exe, POSECAST_SOURCE_DATA_DIR);
}

}  // namespace posecast::server
