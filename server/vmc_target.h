#pragma once
// Where a VMC output sends (--vmc-out, the scene's "vmc_out"). No sockets here.
#include <cstdint>
#include <string>

#include <tl/expected.hpp>

namespace posecast::server {

inline constexpr uint16_t kDefaultVmcReceiverPort = 39539;  // VMC's default receiver port

// --vmc-out HOST:PORT[@AVATAR]
struct VmcTarget {
  std::string host;
  uint16_t port = kDefaultVmcReceiverPort;
  std::string avatar;  // empty: every avatar
};
// "HOST[:PORT][@AVATAR]"; an IPv6 host goes in brackets ("[::1]:39539").
tl::expected<VmcTarget, std::string> parse_vmc_target(const std::string& text);

}  // namespace posecast::server
