#pragma once
// Reads a whole local file with a byte cap, for every file the project loads
// (scene files, .gltf/.glb and their external buffers). Anything but a
// regular file is refused before it is opened: a FIFO would block the open,
// and a device such as /dev/zero never ends. Errors name the path and say
// what is wrong, e.g. "X: is a directory", "X: 1073741824 bytes, limit 16 MiB".
#include <cstdint>
#include <string>
#include <vector>

#include <tl/expected.hpp>

namespace posecast::anim {

enum class FileReadErrorKind { kNotFound, kNotRegular, kTooLarge, kReadFailed };

struct FileReadError {
  FileReadErrorKind kind;
  std::string message;  // starts with the path
};

// Checks that `path` (after following symlinks) names a regular file of at
// most `max_bytes` bytes, without opening it.
tl::expected<std::uint64_t, FileReadError> check_regular_file(const std::string& path, std::uint64_t max_bytes);

// check_regular_file, then reads the file; one that grows while it is read
// is refused (kReadFailed) rather than cut.
tl::expected<std::vector<std::uint8_t>, FileReadError> read_regular_file(const std::string& path,
                                                                        std::uint64_t max_bytes);

// "16 MiB" for whole mebibytes, else "N bytes": limits in messages.
std::string format_byte_limit(std::uint64_t bytes);

}  // namespace posecast::anim
