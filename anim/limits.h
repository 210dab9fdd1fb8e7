#pragma once
#include <cstddef>
#include <cstdint>

namespace posecast::anim {

// Evaluated nodes (joints + helpers) per skeleton. Parent indices are int16_t
// and the wire carries node counts as u16, so this must stay below 32768.
inline constexpr std::size_t kMaxNodes = 1024;
// Keys per track; cursors are uint32_t.
inline constexpr std::size_t kMaxKeysPerTrack = 1u << 24;
static_assert(kMaxNodes < 32768, "parent indices are int16_t");

}  // namespace posecast::anim
