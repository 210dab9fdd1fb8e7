#include "anim/file_read.h"

#include <fcntl.h>
#include <sys/stat.h>
#include <unistd.h>

#include <cerrno>
#include <cstring>

#include <fmt/format.h>

namespace posecast::anim {

namespace {

using Unexpected = tl::unexpected<FileReadError>;

const char* file_type_name(mode_t mode) {
  if (S_ISFIFO(mode)) return "FIFO";
  if (S_ISCHR(mode)) return "character device";
  if (S_ISBLK(mode)) return "block device";
  if (S_ISSOCK(mode)) return "socket";
  return "special file";
}

// Refuses what is not a regular file or is larger than the cap; `st` comes
// from stat (before the open) or fstat (after it).
tl::expected<std::uint64_t, FileReadError> check_stat(const std::string& path, const struct stat& st,
                                                     std::uint64_t max_bytes) {
  if (S_ISDIR(st.st_mode)) return Unexpected({FileReadErrorKind::kNotRegular, path + ": is a directory"});
  if (!S_ISREG(st.st_mode))
    return Unexpected({FileReadErrorKind::kNotRegular,
                       fmt::format("{}: not a regular file ({})", path, file_type_name(st.st_mode))});
  const auto size = std::uint64_t(st.st_size);
  if (size > max_bytes)
    return Unexpected({FileReadErrorKind::kTooLarge,
                       fmt::format("{}: {} bytes, limit {}", path, size, format_byte_limit(max_bytes))});
  return size;
}

class FdCloser {
 public:
  explicit FdCloser(int fd) : fd_(fd) {}
  FdCloser(const FdCloser&) = delete;
  FdCloser& operator=(const FdCloser&) = delete;
  ~FdCloser() { ::close(fd_); }

 private:
  int fd_;
};

}  // namespace

std::string format_byte_limit(std::uint64_t bytes) {
  constexpr std::uint64_t kMiB = std::uint64_t(1) << 20;
  return bytes % kMiB == 0 && bytes > 0 ? fmt::format("{} MiB", bytes / kMiB) : fmt::format("{} bytes", bytes);
}

tl::expected<std::uint64_t, FileReadError> check_regular_file(const std::string& path, std::uint64_t max_bytes) {
  struct stat st {};
  if (::stat(path.c_str(), &st) != 0) {
    const int err = errno;
    if (err == ENOENT || err == ENOTDIR) return Unexpected({FileReadErrorKind::kNotFound, path + ": no such file"});
    return Unexpected({FileReadErrorKind::kReadFailed, fmt::format("{}: {}", path, std::strerror(err))});
  }
  return check_stat(path, st, max_bytes);
}

tl::expected<std::vector<std::uint8_t>, FileReadError> read_regular_file(const std::string& path,
                                                                        std::uint64_t max_bytes) {
  if (auto checked = check_regular_file(path, max_bytes); !checked) return Unexpected(checked.error());
  // O_NONBLOCK: should the path be swapped for a FIFO after the stat, the open
  // returns instead of waiting for a writer; fstat below then refuses it.
  const int fd = ::open(path.c_str(), O_RDONLY | O_NONBLOCK | O_CLOEXEC);
  if (fd < 0) return Unexpected({FileReadErrorKind::kReadFailed, fmt::format("{}: cannot open: {}", path, std::strerror(errno))});
  const FdCloser closer(fd);
  struct stat st {};
  if (::fstat(fd, &st) != 0)
    return Unexpected({FileReadErrorKind::kReadFailed, fmt::format("{}: {}", path, std::strerror(errno))});
  auto size = check_stat(path, st, max_bytes);
  if (!size) return Unexpected(size.error());
  // One byte more than fstat reported, so a file that grows while it is read
  // is noticed instead of being cut at an arbitrary point.
  std::vector<std::uint8_t> bytes(*size + 1);
  std::size_t got = 0;
  while (got < bytes.size()) {
    const ssize_t n = ::read(fd, bytes.data() + got, bytes.size() - got);
    if (n < 0) {
      if (errno == EINTR) continue;
      return Unexpected({FileReadErrorKind::kReadFailed, fmt::format("{}: read failed: {}", path, std::strerror(errno))});
    }
    if (n == 0) break;
    got += std::size_t(n);
  }
  if (got > *size) return Unexpected({FileReadErrorKind::kReadFailed, path + ": changed while being read"});
  bytes.resize(got);
  return bytes;
}

}  // namespace posecast::anim
