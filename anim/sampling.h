#pragma once
// SamplingJob: evaluates a Clip at one clip-local time into local transforms,
// one per skeleton node. Like ozz's SamplingJob, the caller owns everything:
// the job holds spans, Validate() checks them, Run() never allocates.
//
// SamplingContext keeps one key cursor per time track (tracks with the same
// key times share one), so forward playback costs amortised O(1) per track
// (the cursor moves at most a key or two per tick) and a seek or loop wrap
// costs O(log k) (binary search). It is sized once (resize) and rebinds
// itself when the clip changes.
#include <algorithm>
#include <cstdint>
#include <memory>
#include <span>

#include "anim/clip.h"
#include "anim/math.h"
#include "anim/prefetch.h"

namespace posecast::anim {

class SamplingContext {
 public:
  SamplingContext() = default;
  explicit SamplingContext(std::size_t max_nodes) { resize(max_nodes); }
  SamplingContext(const SamplingContext&) = delete;
  SamplingContext& operator=(const SamplingContext&) = delete;
  SamplingContext(SamplingContext&&) = default;
  SamplingContext& operator=(SamplingContext&&) = default;

  // One allocation: a cursor and a scratch interval for each of up to
  // 3 * max_nodes time tracks. Only outside the tick.
  void resize(std::size_t max_nodes);
  std::size_t max_time_tracks() const { return max_time_tracks_; }
  // Forget cached cursors (e.g. the avatar switched clips).
  void invalidate() { clip_ = nullptr; }
  // Starts fetching the cursors of the first `time_tracks` tracks (a clip's
  // time_tracks.size()), for a caller that samples this context soon.
  void prefetch(std::size_t time_tracks) const {
    prefetch_lines(intervals_.get(), std::min(time_tracks, max_time_tracks_) * sizeof(Interval));
  }

  // Per time track, for the sample being computed.
  struct Interval {
    uint32_t cursor;  // interval index, kept between samples
    uint32_t step;    // the key STEP takes at this time (cursor or cursor + 1)
    float u;          // (t - t_c) / (t_c+1 - t_c), clamped to [0, 1]
  };

 private:
  friend struct SamplingJob;
  std::unique_ptr<Interval[]> intervals_;
  std::size_t max_time_tracks_ = 0;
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

// One node of `clip` at clip-local `time` (finite; node < clip.node_count()),
// exactly as SamplingJob gives it, without a context: each track's interval
// is found by binary search (O(log k)), so it suits a few nodes per tick
// (root motion), not a whole pose. No allocation.
Transform sample_node(const Clip& clip, std::size_t node, float time);

// Seek or loop wrap: binary search, counting the inner keys at or before t.
[[gnu::noinline]] inline uint32_t seek_interval(const float* times, uint32_t key_count, float t) {
  uint32_t lo = 1, hi = key_count - 1;  // first inner key with time > t, in [1, key_count - 1]
  while (lo < hi) {
    const uint32_t mid = lo + (hi - lo) / 2;
    if (times[mid] <= t) lo = mid + 1; else hi = mid;
  }
  return lo - 1;
}

// Key interval c of a track at time t: times[c] <= t < times[c + 1], c in
// [0, key_count - 2]; before the first key c = 0, after the last
// c = key_count - 2. `cursor` is a hint (any value is safe): forward
// playback moves it at most a key or two, which is checked first.
[[gnu::always_inline]] inline uint32_t find_interval(const float* times, uint32_t key_count, float t, uint32_t c) {
  const uint32_t last = key_count - 2;
  if (c > last) c = 0;
  if (t >= times[c]) {
    if (c == last || t < times[c + 1]) return c;
    ++c;
    if (c == last || t < times[c + 1]) return c;
  } else if (c == 0) {
    return 0;  // before the first key: hold it
  }
  return seek_interval(times, key_count, t);
}

}  // namespace posecast::anim
