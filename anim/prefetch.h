#pragma once
// Software prefetch of a byte range, for loops that know what the next item
// will read before the hardware can (the next avatar of a tick is a pointer
// away, in memory no stride predicts). A hint: it never faults or waits.
#include <cstddef>
#include <cstdint>

namespace posecast::anim {

inline constexpr std::size_t kCacheLineBytes = 64;

enum class PrefetchFor : int { kRead = 0, kWrite = 1 };

// Every cache line that [begin, begin + bytes) touches.
template <PrefetchFor kFor = PrefetchFor::kRead>
inline void prefetch_lines(const void* begin, std::size_t bytes) {
  if (bytes == 0) return;
  const auto at = reinterpret_cast<std::uintptr_t>(begin);
  for (std::uintptr_t line = at & ~std::uintptr_t(kCacheLineBytes - 1); line < at + bytes; line += kCacheLineBytes)
    __builtin_prefetch(reinterpret_cast<const void*>(line), int(kFor), 3);
}

}  // namespace posecast::anim
