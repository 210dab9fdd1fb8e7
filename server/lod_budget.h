#pragma once
// Level of detail under a tick budget (issue 13 item 6), in the spirit of
// Unreal's Animation Budget Allocator: an avatar runs at an update rate of
// 1, 2 or 4 (advanced, sampled and encoded on every tick, every 2nd or every
// 4th); when the tick's smoothed cost passes kLodDegradeAbove of its budget
// the least important avatars under the allocator's control ("auto") step
// down a rate, and when it falls below kLodRecoverBelow the most important
// degraded ones step back up. The gap between the two thresholds, and the
// kLodTarget both aim at, keep it from oscillating.
//
// LodBudgetJob is the policy as a pure function, run on the tick thread
// every kLodAdjustTicks ticks: no allocation (the order scratch is the
// caller's), no lock, no clock.
#include <cstddef>
#include <cstdint>
#include <span>

#include "proto/control.h"

namespace posecast::server {

// Fractions of the budget. Degrade when the smoothed cost passes
// kLodDegradeAbove ("approaches its budget"), recover below
// kLodRecoverBelow; both aim the estimated cost at kLodTarget, which lies
// between them, so a step in either direction does not cross the other
// threshold by itself.
inline constexpr double kLodDegradeAbove = 0.9;
inline constexpr double kLodTarget = 0.75;
inline constexpr double kLodRecoverBelow = 0.6;
static_assert(kLodRecoverBelow < kLodTarget && kLodTarget < kLodDegradeAbove);
// Ticks between two decisions: a rate-4 avatar's cost shows in 4 ticks, and
// the smoothed cost needs as long again to follow a change.
inline constexpr uint64_t kLodAdjustTicks = 8;
static_assert(kLodAdjustTicks >= 2 * proto::kMaxLodRate);
// Weight of the newest tick in the smoothed cost (an exponential moving
// average): after kLodAdjustTicks ticks an old cost keeps 0.75^8 = 10 %.
inline constexpr double kLodCostSmoothing = 0.25;
// Recovery waits until the cost has stayed below kLodRecoverBelow for this
// many decisions in a row (about a second at 30 Hz): degrading is urgent,
// recovering is not, and a cost that dips for a moment (a quiet spell on a
// shared machine) would otherwise bring avatars back only to drop them again.
inline constexpr uint32_t kLodRecoverAfterDecisions = 4;
// Default budget: half the tick period (--tick-budget).
inline constexpr double kDefaultTickBudgetPercent = 50;

// One decision. Avatars are the entries 0 .. n-1 of the spans. Importance:
// higher priority first, then more subscribers, then the lower index (a
// deterministic order; indices follow avatar ids). The cost of one avatar
// update is estimated as cost_us / sum(1 / rate) over every avatar, so a
// step of an avatar from rate r to 2r saves half of 1/r of it.
//  * cost_us > budget_us * kLodDegradeAbove: from the least important auto
//    avatar on, each steps down (1 -> 2 -> 4, the least important reaching
//    4 before the next one moves) until the estimated saving brings the cost
//    to budget_us * kLodTarget, or every auto avatar runs at 4.
//  * cost_us < budget_us * kLodRecoverBelow and may_recover: from the most important
//    degraded auto avatar on, each steps up while the estimated cost stays
//    at most budget_us * kLodTarget.
//  * otherwise nothing changes.
// Avatars with auto = 0 keep their rate (a fixed `lod`) but count in the
// cost. Returns how many steps it made (0: nothing changed).
struct LodBudgetJob {
  double cost_us = 0;    // smoothed tick cost
  double budget_us = 0;  // > 0
  bool may_recover = true;  // the caller's kLodRecoverAfterDecisions
  std::span<const int32_t> priorities;
  std::span<const uint32_t> subscribers;
  std::span<const uint8_t> auto_lod;  // 1: the allocator chooses this avatar's rate
  std::span<uint8_t> rates;           // in: current (1, 2 or 4); out: new
  std::span<uint32_t> order;          // scratch, at least rates.size()

  bool Validate() const;
  // Whether Run() may change a rate: a threshold is passed and an auto avatar
  // can move that way. Reads only the costs, auto_lod and rates, so a caller
  // can fill priorities and subscribers (scattered reads) only when it does.
  bool acts() const;
  // 0 when Validate() fails.
  std::size_t Run() const;
};

}  // namespace posecast::server
