// The sweep's search against a known threshold: a step holds exactly when
// it is at most `limit`, so the answer is known in closed form.
#include <gtest/gtest.h>

#include <vector>

#include "bench/loadtest/largest_holding.h"

using posecast::loadtest::LargestHolding;

namespace {

std::vector<int> search(LargestHolding& s, int limit) {
  std::vector<int> asked;
  while (!s.done()) {
    asked.push_back(s.next());
    s.record(asked.back() <= limit);
  }
  return asked;
}

}  // namespace

TEST(LargestHolding, DoublesThenBisectsToItsResolution) {
  LargestHolding s(2000, 0.025);
  const std::vector<int> asked = search(s, 3100);
  // 2000 and 4000, then halves: 3000, 3500, 3250, 3125, 3062.
  EXPECT_EQ(asked, (std::vector<int>{2000, 4000, 3000, 3500, 3250, 3125, 3062}));
  EXPECT_EQ(s.lo, 3062);
  EXPECT_EQ(s.hi, 3125);
  EXPECT_LE(s.hi - s.lo, int(s.lo * 0.025));
}

TEST(LargestHolding, AFailingFirstStepLeavesNothingHeld) {
  LargestHolding s(100, 0.05);
  const std::vector<int> asked = search(s, 0);
  // 100 fails, then 50, 25, ... down to 1, none of which holds.
  EXPECT_EQ(asked.front(), 100);
  EXPECT_EQ(s.lo, 0);
  EXPECT_EQ(s.hi, 1);
}

TEST(LargestHolding, StopsAfterItsDoublingsWhenEverythingHolds) {
  LargestHolding s(1, 0.05);
  const std::vector<int> asked = search(s, 1 << 30);
  EXPECT_EQ(int(asked.size()), LargestHolding::kMaxDoublings);
  EXPECT_EQ(s.lo, 1 << (LargestHolding::kMaxDoublings - 1));
  EXPECT_EQ(s.hi, 0);
}

TEST(LargestHolding, TwoSearchesTakingTurnsEachFindTheirOwnLimit) {
  LargestHolding a(2000, 0.025), b(2000, 0.025);
  while (!a.done() || !b.done()) {
    if (!a.done()) a.record(a.next() <= 2500);
    if (!b.done()) b.record(b.next() <= 3100);
  }
  EXPECT_LE(a.lo, 2500);
  EXPECT_GT(a.hi, 2500);
  EXPECT_LE(b.lo, 3100);
  EXPECT_GT(b.hi, 3100);
}
