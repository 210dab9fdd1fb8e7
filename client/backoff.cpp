#include "client/backoff.h"

#include <algorithm>

namespace posecast::client {

std::chrono::milliseconds Backoff::next() {
  const int64_t d = nominal_.count();
  const std::chrono::milliseconds wait{std::uniform_int_distribution<int64_t>(d / 2, d)(rng_)};
  nominal_ = std::min(nominal_ * 2, kReconnectMaxDelay);
  return wait;
}

}  // namespace posecast::client
