#pragma once
// verify --udp: the frames of a subscription with "udp": true (PROTOCOL.md
// §12) received and played out by UdpPlayback at 125 Hz, and each played
// pose checked by PlayoutCheck against the file (--against) unless a frame
// it interpolates is blended or live (counted, as TCP verify counts them).
// Passes when every avatar got its frames, every checked playout is within
// the derived tolerance, and no playout held the same pose for more than 3
// send intervals after the first frame.
#include <atomic>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "client/client_error.h"
#include "client/local_reference.h"
#include "client/udp_playback.h"

namespace posecast::client {

struct UdpVerifyReport {
  bool passed = false;
  struct Avatar {
    uint32_t id = 0;
    uint64_t frames = 0, lost = 0, late = 0, duplicated = 0, reordered = 0, checked = 0, held = 0;
    uint64_t blended_frames = 0;  // flagged blended (§6): playouts that touch one are not compared
    double worst_error_over_tolerance = 0;
    double longest_stall_ms = 0;  // outside an --impair outage (limit: 3 send intervals)
    double outage_stall_ms = 0;   // the stall an --impair outage explains (limit: the outage + 3 send intervals)
    double playout_delay_mean_ms = 0, playout_delay_max_ms = 0;
  };
  std::vector<Avatar> avatars;
  uint64_t datagrams = 0, bytes = 0, deltas = 0, keyframes = 0, dropped = 0;
  std::string impairment;
  double seconds = 0;
  std::vector<std::string> failures;
  nlohmann::json to_json() const;
  std::string to_text() const;
};

// `reference`: the file to check the playouts against (nullptr: none; the
// SKELETONs were checked against it when `playback` opened).
UdpVerifyReport verify_udp(UdpPlayback& playback, LocalReference* reference, std::size_t frames, Millis timeout,
                           const std::atomic<bool>& interrupted);

}  // namespace posecast::client
