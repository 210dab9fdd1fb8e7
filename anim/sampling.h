#pragma once
// SamplingJob: evaluates a Clip at one clip-local time into local transforms,
// one per skeleton node. Like ozz's SamplingJob, the caller owns everything:
// the job holds spans, Validate() checks them, Run() never allocates.
//
// SamplingContext keeps one key cursor per track, so forward playback costs
// amortised O(1) per track (the cursor moves at most a key or two per tick)
// and a seek or loop wrap costs O(log k) (binary search). It is sized once
// (resize) and rebinds itself when the clip changes.
#include <cstdint>
#include <memory>
#include <span>

#include "anim/clip.h"
#include "anim/math.h"

namespace posecast::anim {

class SamplingContext {
 public:
  SamplingContext() = default;
  explicit SamplingContext(std::size_t max_nodes) { resize(max_nodes); }
  SamplingContext(const SamplingContext&) = delete;
  SamplingContext& operator=(const SamplingContext&) = delete;
  SamplingContext(SamplingContext&&) = default;
  SamplingContext& operator=(SamplingContext&&) = default;

  // One allocation for 3 cursors per node. Only outside the tick.
  void resize(std::size_t max_nodes);
  std::size_t max_nodes() const { return max_nodes_; }
  // Forget cached cursors (e.g. the avatar switched clips).
  void invalidate() { clip_ = nullptr; }

 private:
  friend struct SamplingJob;
  std::unique_ptr<uint32_t[]> cursors_;
  std::size_t max_nodes_ = 0;
  const Clip* clip_ = nullptr;
};

struct SamplingJob {
  const Clip* clip = nullptr;
  float time = 0;  // clip-local seconds (see wrap_time)
  SamplingContext* context = nullptr;
  std::span<Transform> output;  // >= clip node count

  bool Validate() const;
  bool Run() const;
};

// Key interval c of a track at time t: key c <= t < key c + 1, c in
// [0, key_count - 2]; before the first key c = 0, after the last
// c = key_count - 2. `cursor` is a hint (any value is safe).
inline float key_time(float t) { return t; }
inline float key_time(const VecKey& k) { return k.time; }
inline float key_time(const QuatKey& k) { return k.time; }

// Seek or loop wrap: binary search, counting the inner keys at or before t.
template <typename Key>
[[gnu::noinline]] uint32_t seek_key_interval(const Key* keys, uint32_t key_count, float t) {
  uint32_t lo = 1, hi = key_count - 1;  // first inner key with time > t, in [1, key_count - 1]
  while (lo < hi) {
    const uint32_t mid = lo + (hi - lo) / 2;
    if (key_time(keys[mid]) <= t) lo = mid + 1; else hi = mid;
  }
  return lo - 1;
}

template <typename Key>
[[gnu::always_inline]] inline uint32_t find_key_interval(const Key* keys, uint32_t key_count, float t,
                                                         uint32_t c) {
  const uint32_t last = key_count - 2;
  if (c > last) c = 0;
  if (t >= key_time(keys[c])) {
    // Forward playback moves at most a key or two per tick: check those first.
    if (c == last || t < key_time(keys[c + 1])) return c;
    ++c;
    if (c == last || t < key_time(keys[c + 1])) return c;
  } else if (c == 0) {
    return 0;  // before the first key: hold it
  }
  return seek_key_interval(keys, key_count, t);
}

inline uint32_t find_interval(const float* times, uint32_t key_count, float t, uint32_t cursor) {
  return find_key_interval(times, key_count, t, cursor);
}

}  // namespace posecast::anim
