#pragma once
// Byte budgets. Every byte a client can make the server hold -- queued
// replies and SKELETONs, the two frames each subscription may hold (charged
// at the largest frame of its encoding), its read and gather buffers -- is
// charged to that client's ClientBytes account and, through it, to the
// server-wide MemoryBudget. A client over its own limit is disconnected; new
// subscriptions that would pass the server-wide limit are refused. I/O thread
// only: plain integers, no atomics.
#include <cstddef>

namespace posecast::server {

inline constexpr std::size_t kDefaultClientBudgetBytes = std::size_t(8) << 20;
inline constexpr std::size_t kDefaultMemoryBudgetBytes = std::size_t(1) << 30;
// A client must at least be able to hold one full control read buffer and a
// few replies, or no request could ever be served.
inline constexpr std::size_t kMinClientBudgetBytes = std::size_t(256) << 10;

struct MemoryBudget {
  std::size_t limit = kDefaultMemoryBudgetBytes;
  std::size_t used = 0;
};

class ClientBytes {
 public:
  ClientBytes(MemoryBudget& global, std::size_t limit) : global_(global), limit_(limit) {}
  ~ClientBytes() { global_.used -= held_; }
  ClientBytes(const ClientBytes&) = delete;
  ClientBytes& operator=(const ClientBytes&) = delete;

  // Charges n bytes; false when the client is now over its own limit (the
  // caller disconnects it; the bytes stay charged until they are released).
  bool charge(std::size_t n) {
    held_ += n;
    global_.used += n;
    return held_ <= limit_;
  }
  void release(std::size_t n) {
    held_ -= n;
    global_.used -= n;
  }
  // Whether n more bytes fit this client's limit, and the server's.
  bool fits_client(std::size_t n) const { return held_ + n <= limit_; }
  bool fits_server(std::size_t n) const { return global_.used + n <= global_.limit; }
  std::size_t held() const { return held_; }
  std::size_t limit() const { return limit_; }
  std::size_t server_limit() const { return global_.limit; }

 private:
  MemoryBudget& global_;
  std::size_t limit_;
  std::size_t held_ = 0;
};

}  // namespace posecast::server
