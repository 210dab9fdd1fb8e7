#pragma once
// The search of a load-test sweep (--sweep, --sweep-clients): doubles from
// `start` while its steps hold, then bisects until the gap between the
// largest that held and the smallest that failed is at most `resolution`
// of the former. A step is asked with next() and answered with record(),
// so that two searches can take turns (--sweep-clients --bare).
#include <algorithm>

namespace posecast::loadtest {

struct LargestHolding {
  static constexpr int kMaxDoublings = 16;

  int lo = 0;  // the largest that held (0: none yet)
  int hi = 0;  // the smallest that failed (0: none yet)
  LargestHolding(int start, double resolution) : n_(std::max(start, 1)), resolution_(resolution) {}

  bool done() const { return hi > 0 ? hi - lo <= std::max(1, int(lo * resolution_)) : doublings_ >= kMaxDoublings; }
  int next() const { return hi > 0 ? lo + (hi - lo) / 2 : n_; }
  void record(bool held) {
    (held ? lo : hi) = next();
    if (hi == 0 && ++doublings_ < kMaxDoublings) n_ *= 2;  // not past the last: start * 2^16 may overflow
  }

 private:
  int n_;
  double resolution_;
  int doublings_ = 0;
};

}  // namespace posecast::loadtest
