#include "server/vmc_target.h"

#include <charconv>

#include <fmt/format.h>

namespace posecast::server {

tl::expected<VmcTarget, std::string> parse_vmc_target(const std::string& text) {
  VmcTarget t;
  std::string rest = text;
  if (const auto at = rest.find('@'); at != std::string::npos) {
    t.avatar = rest.substr(at + 1);
    rest.resize(at);
    if (t.avatar.empty()) return tl::unexpected(fmt::format("\"{}\": empty avatar after @", text));
  }
  std::string port;
  if (!rest.empty() && rest.front() == '[') {
    const auto close = rest.find(']');
    if (close == std::string::npos) return tl::unexpected(fmt::format("\"{}\": missing ]", text));
    t.host = rest.substr(1, close - 1);
    if (close + 1 < rest.size()) {
      if (rest[close + 1] != ':') return tl::unexpected(fmt::format("\"{}\": expected :PORT after ]", text));
      port = rest.substr(close + 2);
      if (port.empty()) return tl::unexpected(fmt::format("\"{}\": empty port", text));
    }
  } else if (const auto colon = rest.rfind(':'); colon != std::string::npos) {
    t.host = rest.substr(0, colon);
    port = rest.substr(colon + 1);
    if (port.empty()) return tl::unexpected(fmt::format("\"{}\": empty port", text));
  } else {
    t.host = rest;
  }
  if (t.host.empty()) return tl::unexpected(fmt::format("\"{}\": expected HOST[:PORT][@AVATAR]", text));
  if (!port.empty()) {
    unsigned value = 0;
    const auto [end, err] = std::from_chars(port.data(), port.data() + port.size(), value);
    if (err != std::errc() || end != port.data() + port.size() || value == 0 || value > 65535)
      return tl::unexpected(fmt::format("\"{}\": port must be 1..65535", text));
    t.port = uint16_t(value);
  }
  return t;
}

}  // namespace posecast::server
