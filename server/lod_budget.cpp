#include "server/lod_budget.h"

#include <algorithm>
#include <cmath>

namespace posecast::server {

bool LodBudgetJob::Validate() const {
  bool valid = std::isfinite(cost_us) && cost_us >= 0 && std::isfinite(budget_us) && budget_us > 0;
  const std::size_t n = rates.size();
  valid &= priorities.size() == n && subscribers.size() == n && auto_lod.size() == n && order.size() >= n;
  if (!valid) return false;
  for (const uint8_t r : rates) valid &= proto::is_lod_rate(r);
  return valid;
}

bool LodBudgetJob::acts() const {
  const bool degrade = cost_us > budget_us * kLodDegradeAbove;
  const bool recover = may_recover && cost_us < budget_us * kLodRecoverBelow;
  if (!degrade && !recover) return false;
  const std::size_t n = std::min(rates.size(), auto_lod.size());
  for (std::size_t i = 0; i < n; ++i)
    if (auto_lod[i] && (degrade ? rates[i] < proto::kMaxLodRate : rates[i] > 1)) return true;
  return false;
}

std::size_t LodBudgetJob::Run() const {
  if (!Validate() || !acts()) return 0;
  const bool degrade = cost_us > budget_us * kLodDegradeAbove;
  const std::size_t n = rates.size();
  double updates_per_tick = 0;  // sum of 1 / rate
  for (const uint8_t r : rates) updates_per_tick += 1.0 / r;
  if (updates_per_tick <= 0) return 0;
  const double per_update_us = cost_us / updates_per_tick;

  // Candidates only, least important first. std::sort sorts in place.
  std::size_t m = 0;
  for (std::size_t i = 0; i < n; ++i)
    if (auto_lod[i] && (degrade ? rates[i] < proto::kMaxLodRate : rates[i] > 1)) order[m++] = uint32_t(i);
  if (m == 0) return 0;
  std::sort(order.begin(), order.begin() + std::ptrdiff_t(m), [this](uint32_t a, uint32_t b) {
    if (priorities[a] != priorities[b]) return priorities[a] < priorities[b];
    if (subscribers[a] != subscribers[b]) return subscribers[a] < subscribers[b];
    return a > b;
  });

  const double target_us = budget_us * kLodTarget;
  std::size_t steps = 0;
  if (degrade) {
    double cost = cost_us;
    for (std::size_t k = 0; k < m && cost > target_us; ++k) {
      uint8_t& r = rates[order[k]];
      while (r < proto::kMaxLodRate && cost > target_us) {
        cost -= per_update_us / (2.0 * r);  // 1/r - 1/(2r) of an update
        r = uint8_t(r * 2);
        ++steps;
      }
    }
    return steps;
  }
  double cost = cost_us;
  for (std::size_t k = m; k-- > 0;) {
    uint8_t& r = rates[order[k]];
    while (r > 1 && cost + per_update_us / r <= target_us) {  // 2/r - 1/r of an update
      cost += per_update_us / r;
      r = uint8_t(r / 2);
      ++steps;
    }
    if (r > 1) break;  // the next one is less important: it waits for this one
  }
  return steps;
}

}  // namespace posecast::server
