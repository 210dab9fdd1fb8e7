#pragma once
// TickNotifier: wakes the I/O thread after each tick through an eventfd:
// one write(2) from the tick thread, no allocation, no lock. The I/O side
// waits on it with an Asio stream_descriptor.
#include <sys/eventfd.h>
#include <unistd.h>

#include <cstdint>

namespace posecast::server {

class TickNotifier {
 public:
  TickNotifier() : fd_(::eventfd(0, EFD_NONBLOCK | EFD_CLOEXEC)) {}
  ~TickNotifier() {
    if (fd_ >= 0) ::close(fd_);
  }
  TickNotifier(const TickNotifier&) = delete;
  TickNotifier& operator=(const TickNotifier&) = delete;

  int fd() const { return fd_; }
  void notify() {
    const uint64_t one = 1;
    [[maybe_unused]] ssize_t n = ::write(fd_, &one, sizeof one);
  }
  // Clears pending notifications; returns how many were pending.
  uint64_t drain() {
    uint64_t n = 0;
    return ::read(fd_, &n, sizeof n) == sizeof n ? n : 0;
  }

 private:
  int fd_;
};

}  // namespace posecast::server
