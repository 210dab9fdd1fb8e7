#pragma once
// Backoff: the waits between reconnect attempts (`--reconnect`). The first
// failed attempt waits about kReconnectFirstDelay, each further one twice as
// long up to the cap; a successful connection starts over. Each wait is drawn
// uniformly from [d/2, d] of its nominal delay d, so clients that lost the
// same server do not all come back in the same instant, and none waits less
// than half the schedule.
#include <chrono>
#include <cstdint>
#include <random>

namespace posecast::client {

inline constexpr std::chrono::milliseconds kReconnectFirstDelay{100};
inline constexpr std::chrono::milliseconds kReconnectMaxDelay{5000};
static_assert(kReconnectFirstDelay.count() > 0 && kReconnectFirstDelay <= kReconnectMaxDelay);

class Backoff {
 public:
  explicit Backoff(uint64_t seed = std::random_device{}()) : rng_(seed) {}
  // The wait before the next attempt; advances the schedule.
  std::chrono::milliseconds next();
  void reset() { nominal_ = kReconnectFirstDelay; }

 private:
  std::chrono::milliseconds nominal_ = kReconnectFirstDelay;
  std::mt19937_64 rng_;
};

}  // namespace posecast::client
