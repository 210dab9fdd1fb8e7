// packaging/posecast.service: the directives issue 16 asks for, the command
// line pointing at the package's conffile, and MemoryMax recomputed from the
// server's own constants, so a change of a default cannot leave the unit's
// limit behind.
#include <fstream>
#include <map>
#include <sstream>
#include <string>

#include <gtest/gtest.h>

#include "proto/wire.h"
#include "server/http_server.h"
#include "server/memory_budget.h"
#include "server/server_app.h"
#include "server/session.h"

namespace {

// [Service] section: key -> value (the last one wins, as in systemd).
std::map<std::string, std::string> service_section(const std::string& path) {
  std::ifstream in(path);
  EXPECT_TRUE(in) << path;
  std::map<std::string, std::string> out;
  std::string line, section;
  while (std::getline(in, line)) {
    if (line.empty() || line[0] == '#') continue;
    if (line[0] == '[') {
      section = line;
      continue;
    }
    const auto eq = line.find('=');
    if (section == "[Service]" && eq != std::string::npos) out[line.substr(0, eq)] = line.substr(eq + 1);
  }
  return out;
}

std::string first_line(const std::string& path) {
  std::ifstream in(path);
  std::string line;
  std::getline(in, line);
  return line;
}

const std::string kUnit = std::string(POSECAST_SOURCE_DIR) + "/packaging/posecast.service";

}  // namespace

TEST(ServiceUnit, RunsThePackagedServerOnTheConffileSandboxed) {
  auto s = service_section(kUnit);
  const std::string conffile = first_line(std::string(POSECAST_SOURCE_DIR) + "/packaging/debian/conffiles");
  EXPECT_EQ(conffile, "/etc/posecast/scene.json");
  EXPECT_EQ(s["ExecStart"], "/usr/bin/posecast-server --config " + conffile);
  EXPECT_EQ(s["User"], "posecast");
  EXPECT_EQ(s["ProtectSystem"], "strict");
  EXPECT_EQ(s["ProtectHome"], "yes");
  EXPECT_EQ(s["NoNewPrivileges"], "yes");
  EXPECT_EQ(s["PrivateTmp"], "yes");
  EXPECT_EQ(s["RestrictAddressFamilies"], "AF_INET AF_INET6 AF_UNIX");
  EXPECT_EQ(s["Restart"], "on-failure");
  EXPECT_EQ(s["KillSignal"], "SIGTERM");
}

TEST(ServiceUnit, MemoryMaxIsTheBudgetPlusWhatTheServerHoldsOutsideIt) {
  using namespace posecast;
  const std::size_t clients = server::ServerOptions{}.max_clients;
  // Linux doubles SO_SNDBUF for its bookkeeping (socket(7)).
  const std::size_t kernel_send = 2 * std::size_t(server::kSendBufferBytes);
  const std::size_t read_buffer = proto::kMaxControlBytes;
  const std::size_t http_header = server::kMaxHttpHeaderBytes;  // plain HTTP connections, also up to max_clients
  constexpr std::size_t kProcessAndSceneBytes = std::size_t(256) << 20;
  const std::size_t expected =
      server::kDefaultMemoryBudgetBytes + clients * (kernel_send + read_buffer + http_header) + kProcessAndSceneBytes;
  const std::string value = service_section(kUnit)["MemoryMax"];
  ASSERT_FALSE(value.empty());
  ASSERT_EQ(value.back(), 'M') << value;
  EXPECT_EQ(std::stoull(value.substr(0, value.size() - 1)) << 20, expected)
      << "MemoryMax=" << value << "; the constants give " << (expected >> 20) << "M";
}
