#pragma once
// ClientFleet: M client connections (TCP, WebSocket, or TCP control + UDP datagrams) in one process (its own, so their CPU is
// not charged to the server), each subscribing to K avatars. It counts frames
// per client in the measurement window, sequence gaps and arrival jitter
// (|inter-arrival - period|), reading only the pose headers.
#include <cstdint>
#include <string>

#include <nlohmann/json.hpp>

namespace posecast::loadtest {

struct FleetOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 0;     // TCP: the tick rate is asked here
  uint16_t ws_port = 0;  // set: the fleet connects over WebSocket to this HTTP port
  bool udp = false;      // subscriptions with "udp": true: frames as datagrams, control on TCP
  int clients = 10;
  int per_client = 10;  // 0: every avatar
  int avatars = 0;      // avatars on the server (ids 0..avatars-1)
  std::string encoding = "TRS_Q";
  double warmup_s = 1, seconds = 10;
};

// Runs the fleet to the end of its window; returns the result as JSON:
// connected, frames, expected, min_client_ratio, mean_client_ratio, gaps,
// arrival_jitter_us_p50 / p99 / max, bytes, errors, cpu_s.
nlohmann::json run_fleet(const FleetOptions& o);

}  // namespace posecast::loadtest
