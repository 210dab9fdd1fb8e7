#pragma once
// A fixed log-linear histogram of microsecond values (about 6 % resolution,
// 0 us .. 67 s), so recording allocates nothing and percentiles need no sort.
#include <array>
#include <cstdint>

namespace posecast::server {

class Histogram {
 public:
  static constexpr int kLinear = 64, kSubBuckets = 16, kOctaves = 20;
  static constexpr int kBuckets = kLinear + kSubBuckets * kOctaves;

  void add(uint64_t v) {
    ++counts_[bucket(v)];
    ++total_;
    if (v > max_) max_ = v;
  }
  void clear() { *this = Histogram{}; }
  uint64_t total() const { return total_; }
  uint64_t max() const { return max_; }
  // Upper edge of the bucket holding the p-quantile (p in [0, 1]); 0 when empty.
  uint64_t percentile(double p) const {
    if (total_ == 0) return 0;
    const uint64_t rank = uint64_t(p * double(total_ - 1)) + 1;
    uint64_t seen = 0;
    for (int b = 0; b < kBuckets; ++b) {
      seen += counts_[b];
      if (seen >= rank) return upper_edge(b) < max_ ? upper_edge(b) : max_;
    }
    return max_;
  }

  static int bucket(uint64_t v) {
    if (v < kLinear) return int(v);
    const int msb = 63 - __builtin_clzll(v);  // >= 6
    const int octave = msb - 6;
    if (octave >= kOctaves) return kBuckets - 1;
    const int sub = int((v >> (msb - 4)) & (kSubBuckets - 1));
    return kLinear + octave * kSubBuckets + sub;
  }
  static uint64_t upper_edge(int b) {
    if (b < kLinear) return uint64_t(b);
    const int octave = (b - kLinear) / kSubBuckets, sub = (b - kLinear) % kSubBuckets;
    const int msb = octave + 6;
    return ((uint64_t(kSubBuckets + sub + 1)) << (msb - 4)) - 1;
  }

 private:
  std::array<uint32_t, kBuckets> counts_{};
  uint64_t total_ = 0, max_ = 0;
};

}  // namespace posecast::server
