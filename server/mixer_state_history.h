#pragma once
// MixerStateHistory: an avatar's last kMixerStateHistory mixer states, one per
// tick that changed the mixer non-continuously (a `set`, and the first tick),
// written by the tick thread and read by the I/O thread for the `state`
// reply (PROTOCOL.md §4). Each entry is a sequence lock over relaxed atomic
// words: the writer never waits or allocates, and a reader that raced a
// rewrite sees the entry as absent, never torn.
#include <array>
#include <atomic>
#include <cstdint>
#include <cstring>
#include <optional>
#include <type_traits>

#include "anim/mixer.h"

namespace posecast::server {

inline constexpr std::size_t kMixerStateHistory = 8;

struct MixerStateRecord {
  uint64_t generation = 0;  // +1 per recorded change, from 0 for the avatar's first tick
  uint64_t tick = 0;        // the tick whose frame this state (after that tick's advance) evaluated
  anim::MixerState mixer;
};
static_assert(std::is_trivially_copyable_v<MixerStateRecord>);

class MixerStateHistory {
 public:
  // Tick thread.
  void record(uint64_t tick, const anim::MixerState& mixer) {
    Entry& e = entries_[next_generation_ % kMixerStateHistory];
    const MixerStateRecord rec{.generation = next_generation_++, .tick = tick, .mixer = mixer};
    const uint64_t seq = e.seq.load(std::memory_order_relaxed);
    e.seq.store(seq + 1, std::memory_order_relaxed);  // odd: being written
    std::atomic_thread_fence(std::memory_order_release);
    std::array<uint64_t, kWords> words{};
    std::memcpy(words.data(), &rec, sizeof rec);
    for (std::size_t k = 0; k < kWords; ++k) e.words[k].store(words[k], std::memory_order_relaxed);
    e.seq.store(seq + 2, std::memory_order_release);
  }
  // Any thread: entry k (< kMixerStateHistory), if written and not being rewritten.
  std::optional<MixerStateRecord> read(std::size_t k) const {
    const Entry& e = entries_[k];
    const uint64_t before = e.seq.load(std::memory_order_acquire);
    if (before == 0 || (before & 1)) return std::nullopt;
    std::array<uint64_t, kWords> words;
    for (std::size_t w = 0; w < kWords; ++w) words[w] = e.words[w].load(std::memory_order_relaxed);
    std::atomic_thread_fence(std::memory_order_acquire);
    if (e.seq.load(std::memory_order_relaxed) != before) return std::nullopt;
    MixerStateRecord rec;
    std::memcpy(static_cast<void*>(&rec), words.data(), sizeof rec);  // trivially copyable (asserted above)
    return rec;
  }

 private:
  static constexpr std::size_t kWords = (sizeof(MixerStateRecord) + 7) / 8;
  struct Entry {
    std::atomic<uint64_t> seq{0};
    std::array<std::atomic<uint64_t>, kWords> words{};
  };
  std::array<Entry, kMixerStateHistory> entries_{};
  uint64_t next_generation_ = 0;  // tick thread only
};

}  // namespace posecast::server
