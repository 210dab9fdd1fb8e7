#pragma once
// The Prometheus text exposition (format 0.0.4) of the server's figures,
// for GET /metrics: the same numbers as the `stats` reply, named and typed
// the Prometheus way (seconds and bytes, counters ending in _total), and
// posecast_build_info{version,commit} 1.
#include <array>
#include <cstddef>
#include <string>

#include "server/memory_budget.h"
#include "server/server_stats.h"
#include "server/session.h"

namespace posecast::server {

struct MetricsInputs {
  const ServerStats& stats;
  const MemoryBudget& memory;
  std::array<std::size_t, kTransports> clients_by_transport{};
  std::size_t avatars = 0;
  int tick_hz = 0;
  int tick_threads = 1;
  int io_threads = 1;
  uint64_t resident_bytes = 0;
};

std::string prometheus_text(const MetricsInputs& in);

}  // namespace posecast::server
