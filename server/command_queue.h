#pragma once
// CommandQueue: avatar commands (set clip / rate / pause / seek) from the I/O
// thread to the tick thread. A fixed single-producer single-consumer ring of
// plain structs: no allocation, no lock; a full ring refuses the command.
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <optional>

namespace posecast::server {

struct AvatarCommand {
  uint32_t avatar = 0;
  int32_t clip = -1;  // -1: keep
  bool set_rate = false, set_paused = false, seek = false;
  double rate = 1;
  bool paused = false;
  double seek_time = 0;
};

class CommandQueue {
 public:
  static constexpr std::size_t kCapacity = 1024;
  static_assert((kCapacity & (kCapacity - 1)) == 0, "power of two");

  bool push(const AvatarCommand& c) {  // producer (I/O thread)
    const std::size_t head = head_.load(std::memory_order_relaxed);
    if (head - tail_.load(std::memory_order_acquire) == kCapacity) return false;
    ring_[head & (kCapacity - 1)] = c;
    head_.store(head + 1, std::memory_order_release);
    return true;
  }
  std::optional<AvatarCommand> pop() {  // consumer (tick thread)
    const std::size_t tail = tail_.load(std::memory_order_relaxed);
    if (tail == head_.load(std::memory_order_acquire)) return std::nullopt;
    AvatarCommand c = ring_[tail & (kCapacity - 1)];
    tail_.store(tail + 1, std::memory_order_release);
    return c;
  }

 private:
  std::array<AvatarCommand, kCapacity> ring_{};
  alignas(64) std::atomic<std::size_t> head_{0};
  alignas(64) std::atomic<std::size_t> tail_{0};
};

}  // namespace posecast::server
