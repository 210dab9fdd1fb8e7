#pragma once

namespace posecast::client {

// CONVENTIONS.md 11.
inline constexpr int kExitOk = 0;
inline constexpr int kExitCheckFailed = 1;
inline constexpr int kExitUsage = 2;

}  // namespace posecast::client
