// LodBudgetJob, the tick budget's policy as a pure function (lod_budget.h):
// which avatars step down or up for given costs, priorities, subscriber
// counts and rates. Every expectation is worked out by hand in the comments
// from the header's rules: one update costs cost / sum(1 / rate); a step
// r -> 2r saves 1/(2r) of it, a step r -> r/2 adds 1/r of it; degrade above
// 90 % of the budget and recover below 60 %, both aiming at 75 %.
#include <array>
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "server/lod_budget.h"

using posecast::server::LodBudgetJob;

namespace {

struct Case {
  std::vector<int32_t> priorities;
  std::vector<uint32_t> subscribers;
  std::vector<uint8_t> auto_lod;
  std::vector<uint8_t> rates;
  std::vector<uint32_t> order = std::vector<uint32_t>(priorities.size());

  std::size_t run(double cost_us, double budget_us, bool may_recover = true) {
    return LodBudgetJob{.cost_us = cost_us, .budget_us = budget_us, .may_recover = may_recover, .priorities = priorities, .subscribers = subscribers,
                        .auto_lod = auto_lod, .rates = rates, .order = order}
        .Run();
  }
};

Case equal_avatars(std::vector<uint8_t> rates) {
  const std::size_t n = rates.size();
  return Case{std::vector<int32_t>(n, 0), std::vector<uint32_t>(n, 0), std::vector<uint8_t>(n, 1), std::move(rates)};
}

}  // namespace

TEST(LodBudget, OverBudgetTheLeastImportantReachRateFourBeforeTheNextMoves) {
  // 4 equal avatars at rate 1, cost 100 of 100: per update 100 / 4 = 25,
  // target 75. Ties go to the highest index first: avatar 3 saves 12.5
  // (1 -> 2, cost 87.5) and 6.25 (2 -> 4, 81.25); avatar 2 saves 12.5
  // (1 -> 2, 68.75 <= 75): done.
  Case c = equal_avatars({1, 1, 1, 1});
  EXPECT_EQ(c.run(100, 100), 3u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{1, 1, 2, 4}));
  // The cost that estimate predicts, 68.75, lies between the thresholds
  // (60 and 90): the next decision changes nothing (no oscillation).
  EXPECT_EQ(c.run(68.75, 100), 0u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{1, 1, 2, 4}));
}

TEST(LodBudget, PriorityThenFewestSubscribersDegradeFirst) {
  // Cost 200 of 100: per update 200 / 4 = 50, target 75, so 125 to save.
  // Order, least important first: the priority-0 avatars by subscribers
  // (3: none, 2: one, 1: three), then avatar 0 (priority 5). Each of 3, 2, 1
  // saves 25 + 12.5 going to 4 (cost 162.5, 125, 87.5); avatar 0 saves 25
  // going to 2 (62.5): done with it at 2.
  Case c{{5, 0, 0, 0}, {0, 3, 1, 0}, {1, 1, 1, 1}, {1, 1, 1, 1}};
  EXPECT_EQ(c.run(200, 100), 7u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{2, 4, 4, 4}));
}

TEST(LodBudget, FixedAvatarsKeepTheirRateButCountInTheCost) {
  // Avatar 1 is fixed at 1 (lod 1), avatar 2 fixed at 4. Updates per tick:
  // 1 + 1 + 1/4 = 2.25; cost 90.1 of 100 -> per update 40.04, target 75.
  // Only avatar 0 may move: 1 -> 2 saves 20.02 (70.08 <= 75).
  Case c{{0, -7, -7}, {0, 0, 0}, {1, 0, 0}, {1, 1, 4}};
  EXPECT_EQ(c.run(90.1, 100), 1u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{2, 1, 4}));
  // Overloaded with every auto avatar at 4: nothing left to do.
  Case all{{0, 0}, {0, 0}, {1, 0}, {4, 1}};
  EXPECT_EQ(all.run(1000, 100), 0u);
  EXPECT_EQ(all.rates, (std::vector<uint8_t>{4, 1}));
}

TEST(LodBudget, BetweenTheThresholdsNothingMoves) {
  for (const double cost : {60.0, 75.0, 89.9, 90.0}) {
    Case c = equal_avatars({4, 2, 1});
    EXPECT_EQ(c.run(cost, 100), 0u) << cost;
    EXPECT_EQ(c.rates, (std::vector<uint8_t>{4, 2, 1})) << cost;
  }
}

TEST(LodBudget, UnderBudgetTheMostImportantRecoverFirstUpToTheTarget) {
  // Rates 4, 4, 2, 1, cost 50 of 100: updates per tick 0.25 + 0.25 + 0.5 +
  // 1 = 2, per update 25, target 75. Most important first is avatar 0
  // (lowest index): 4 -> 2 adds 6.25 (56.25), 2 -> 1 adds 12.5 (68.75).
  // Avatar 1: 4 -> 2 adds 6.25 (75 <= 75), 2 -> 1 would reach 87.5: it
  // stops at 2, and avatar 2, less important, waits for it.
  Case c = equal_avatars({4, 4, 2, 1});
  EXPECT_EQ(c.run(50, 100, false), 0u);  // not below the threshold for long enough yet
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{4, 4, 2, 1}));
  EXPECT_EQ(c.run(50, 100), 3u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{1, 2, 2, 1}));
}

TEST(LodBudget, RecoveryFollowsImportanceTheOtherWay) {
  // Priority 3 recovers before priority 0 although its index is higher; with
  // equal priority, more subscribers first. Rates 2, 2, 2, cost 40 of 100:
  // updates 1.5, per update 26.67, each 2 -> 1 adds 13.33: avatar 2
  // (priority 3) to 53.33, avatar 1 (4 subscribers) to 66.67; avatar 0 would
  // reach 80 > 75.
  Case c{{0, 0, 3}, {1, 4, 0}, {1, 1, 1}, {2, 2, 2}};
  EXPECT_EQ(c.run(40, 100), 2u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{2, 1, 1}));
  // Next decision, cost 50: updates 2.5, per update 20; avatar 0 adds 10 (60).
  EXPECT_EQ(c.run(50, 100), 1u);
  EXPECT_EQ(c.rates, (std::vector<uint8_t>{1, 1, 1}));
  EXPECT_EQ(c.run(10, 100), 0u);  // nothing degraded: nothing to recover
}

TEST(LodBudget, Validity) {
  Case ok = equal_avatars({1, 2});
  const auto job = [](Case& c) {
    return LodBudgetJob{.cost_us = 100, .budget_us = 100, .priorities = c.priorities, .subscribers = c.subscribers,
                        .auto_lod = c.auto_lod, .rates = c.rates, .order = c.order};
  };
  EXPECT_TRUE(job(ok).Validate());
  LodBudgetJob empty;  // no avatars
  empty.budget_us = 1;
  EXPECT_TRUE(empty.Validate());
  Case c = ok;
  c.priorities.pop_back();
  EXPECT_FALSE(job(c).Validate());
  c = ok;
  c.subscribers.pop_back();
  EXPECT_FALSE(job(c).Validate());
  c = ok;
  c.auto_lod.pop_back();
  EXPECT_FALSE(job(c).Validate());
  c = ok;
  c.order.pop_back();
  EXPECT_FALSE(job(c).Validate());
  c = ok;
  c.rates[1] = 3;  // not 1, 2 or 4
  EXPECT_FALSE(job(c).Validate());
  EXPECT_EQ(job(c).Run(), 0u);
  EXPECT_EQ(c.rates[1], 3);  // untouched
  c = ok;
  auto j = job(c);
  j.budget_us = 0;
  EXPECT_FALSE(j.Validate());
  j = job(c);
  j.cost_us = std::nan("");
  EXPECT_FALSE(j.Validate());
  j.cost_us = -1;
  EXPECT_FALSE(j.Validate());
}
