// The posecast-server binary: first stdout line `listening on HOST:PORT` with
// the real port (also for --port 0), SIGTERM exits 0 within a second, bad
// configurations exit 2 with the file named, a SIGTERM while the scene loads
// exits 0 as well; --version, WELCOME and `stats` name the CMake project's
// version.
#include <fcntl.h>
#include <poll.h>
#include <signal.h>
#include <sys/stat.h>
#include <sys/wait.h>
#include <unistd.h>

#include <algorithm>
#include <chrono>
#include <cstdio>
#include <fstream>
#include <map>
#include <regex>
#include <set>
#include <string>
#include <thread>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

#include "client/connection.h"
#include "proto/control.h"

using namespace std::chrono_literals;

namespace {

struct Child {
  pid_t pid = -1;
  FILE* out = nullptr;
};

// stdout comes back through a pipe; stderr goes to `stderr_path` when one is given.
Child spawn(const std::vector<std::string>& args, const std::string& stderr_path = "") {
  int fds[2];
  EXPECT_EQ(pipe(fds), 0);
  Child c;
  c.pid = fork();
  if (c.pid == 0) {
    dup2(fds[1], 1);
    if (!stderr_path.empty()) {
      const int err = open(stderr_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0600);
      dup2(err, 2);
    }
    close(fds[0]);
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  close(fds[1]);
  c.out = fdopen(fds[0], "r");
  return c;
}

int wait_exit(pid_t pid, std::chrono::milliseconds limit, std::chrono::milliseconds* took = nullptr) {
  const auto t0 = std::chrono::steady_clock::now();
  int status = 0;
  while (std::chrono::steady_clock::now() - t0 < limit) {
    if (waitpid(pid, &status, WNOHANG) == pid) {
      if (took) *took = std::chrono::duration_cast<std::chrono::milliseconds>(std::chrono::steady_clock::now() - t0);
      return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    }
    std::this_thread::sleep_for(10ms);
  }
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
  return -1;
}

}  // namespace

TEST(ServerBinary, ListensOnEphemeralPortAndStopsOnSigterm) {
  Child c = spawn({POSECAST_SERVER_BIN, "--port", "0", "--http-port", "off", "--demo", "3", "--quiet"});
  char line[256] = {};
  ASSERT_NE(fgets(line, sizeof line, c.out), nullptr);
  unsigned port = 0;
  ASSERT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << line;
  ASSERT_GT(port, 0u);
  posecast::client::Connection conn;
  ASSERT_TRUE(conn.connect("127.0.0.1", uint16_t(port), 2000ms));
  auto w = conn.handshake("binary-test", 2000ms);
  ASSERT_TRUE(w) << w.error();
  EXPECT_EQ(w->tick_hz, 30);
  kill(c.pid, SIGTERM);
  std::chrono::milliseconds took{};
  EXPECT_EQ(wait_exit(c.pid, 3000ms, &took), 0);
  EXPECT_LT(took.count(), 1000);
  fclose(c.out);
}

TEST(ServerBinary, PrintsTheHttpPortOnTheSecondLine) {
  Child c = spawn({POSECAST_SERVER_BIN, "--port", "0", "--http-port", "0", "--demo", "1", "--quiet"});
  char line[256] = {};
  ASSERT_NE(fgets(line, sizeof line, c.out), nullptr);
  unsigned port = 0, http = 0;
  ASSERT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << line;
  ASSERT_NE(fgets(line, sizeof line, c.out), nullptr);
  ASSERT_EQ(sscanf(line, "http on 127.0.0.1:%u", &http), 1) << line;
  EXPECT_GT(http, 0u);
  EXPECT_NE(http, port);
  kill(c.pid, SIGTERM);
  EXPECT_EQ(wait_exit(c.pid, 3000ms), 0);
  fclose(c.out);
}

TEST(ServerBinary, BadOptionsAndScenesExitTwo) {
  const std::string dir = ::testing::TempDir();
  const std::string bad = dir + "/bad_scene.json";
  FILE* f = fopen(bad.c_str(), "w");
  fputs(R"({"avatars": [{"name": "x", "file": "builtin:demo", "rate": "fast"}]})", f);
  fclose(f);
  for (const auto& args : std::vector<std::vector<std::string>>{
           {POSECAST_SERVER_BIN, "--hz", "10"},
           {POSECAST_SERVER_BIN, "--tick-threads", "0"},
           {POSECAST_SERVER_BIN, "--tick-threads", "65"},
           {POSECAST_SERVER_BIN, "--tick-threads", "two"},
           {POSECAST_SERVER_BIN, "--config", bad},
           {POSECAST_SERVER_BIN, "--config", "/nonexistent.json"},
           {POSECAST_SERVER_BIN, "--bind", "not-an-address", "--port", "0"},
           {POSECAST_SERVER_BIN, "--port", "0", "--http-port", "65536"},
           {POSECAST_SERVER_BIN, "--port", "0", "--http-port", "on"}}) {
    Child c = spawn(args);
    EXPECT_EQ(wait_exit(c.pid, 5000ms), 2) << args[1];
    fclose(c.out);
  }
  Child help = spawn({POSECAST_SERVER_BIN, "--help"});
  EXPECT_EQ(wait_exit(help.pid, 5000ms), 0);
  fclose(help.out);
}

// Issue 9 item 6: a FIFO or a device as --config is refused (exit 2) before it
// is opened; the FIFO used to block forever and /dev/zero to grow the server
// until bad_alloc.
TEST(ServerBinary, ConfigThatIsNotARegularFileExitsTwo) {
  const std::string fifo = ::testing::TempDir() + "/config_fifo.json";
  unlink(fifo.c_str());
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  for (const std::string& config : {fifo, std::string("/dev/zero")}) {
    Child c = spawn({POSECAST_SERVER_BIN, "--config", config, "--port", "0", "--http-port", "off"});
    EXPECT_EQ(wait_exit(c.pid, 5000ms), 2) << config;
    fclose(c.out);
  }
  unlink(fifo.c_str());
}

namespace {

// True once /proc/PID/status lists `sig` among the caught signals (SigCgt,
// a hex mask with bit sig - 1), polling until `limit`.
bool wait_until_catches(pid_t pid, int sig, std::chrono::milliseconds limit) {
  const auto until = std::chrono::steady_clock::now() + limit;
  const std::string path = "/proc/" + std::to_string(pid) + "/status";
  while (std::chrono::steady_clock::now() < until) {
    std::ifstream status(path);
    for (std::string line; std::getline(status, line);)
      if (line.rfind("SigCgt:", 0) == 0 && (std::stoull(line.substr(7), nullptr, 16) >> (sig - 1) & 1)) return true;
    std::this_thread::sleep_for(2ms);
  }
  return false;
}

}  // namespace

// Issue 9 item 11: a SIGTERM that arrives while a big scene loads, before the
// server listens, used to kill it with the default action (status 143).
TEST(ServerBinary, SigtermDuringSceneLoadExitsZero) {
  const std::string scene = ::testing::TempDir() + "/slow_scene.json";
  FILE* f = fopen(scene.c_str(), "w");
  ASSERT_NE(f, nullptr);
  fputs("{\"avatars\": [", f);
  constexpr int kAvatars = 40;  // distinct seeds: each is generated and imported (0.05-0.2 s apiece)
  for (int i = 0; i < kAvatars; ++i)
    fprintf(f, "%s{\"name\": \"r%d\", \"file\": \"builtin:random\", \"joints\": 1000, \"seed\": %d}", i ? "," : "", i, i + 1);
  fputs("]}", f);
  fclose(f);
  Child c = spawn({POSECAST_SERVER_BIN, "--config", scene, "--port", "0", "--http-port", "off", "--quiet"});
  // Not a fixed sleep: a sanitizer build on a busy machine may not reach
  // main() within it, and the default action then kills it (143) before the
  // code under test runs. Wait until the process catches SIGTERM.
  ASSERT_TRUE(wait_until_catches(c.pid, SIGTERM, 30s)) << "the server never installed its SIGTERM handler";
  pollfd pfd{fileno(c.out), POLLIN, 0};
  ASSERT_EQ(poll(&pfd, 1, 0), 0) << "the scene loaded before the stop; make it bigger";
  kill(c.pid, SIGTERM);
  EXPECT_EQ(wait_exit(c.pid, 120000ms), 0);
  char line[256] = {};
  EXPECT_EQ(fgets(line, sizeof line, c.out), nullptr) << "listened after the stop: " << line;
  fclose(c.out);
  unlink(scene.c_str());
}

// Issue 16: one version, from CMakeLists.txt's project(), and the commit (a
// short hash, or "unknown" outside git) in --version, WELCOME and `stats`.
TEST(ServerBinary, VersionIsTheProjectVersionEverywhere) {
  const std::regex line_form(std::string("posecast-server ") + std::regex_replace(POSECAST_PROJECT_VERSION, std::regex("\\."), "\\.") +
                             " \\(([0-9a-f]{7,}|unknown)\\)");
  Child v = spawn({POSECAST_SERVER_BIN, "--version"});
  char line[256] = {};
  ASSERT_NE(fgets(line, sizeof line, v.out), nullptr);
  EXPECT_EQ(wait_exit(v.pid, 5000ms), 0);
  fclose(v.out);
  std::string version_line(line);
  if (!version_line.empty() && version_line.back() == '\n') version_line.pop_back();
  std::smatch m;
  ASSERT_TRUE(std::regex_match(version_line, m, line_form)) << version_line;
  const std::string commit = m[1];

  Child c = spawn({POSECAST_SERVER_BIN, "--port", "0", "--http-port", "off", "--demo", "1", "--quiet"});
  ASSERT_NE(fgets(line, sizeof line, c.out), nullptr);
  unsigned port = 0;
  ASSERT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << line;
  posecast::client::Connection conn;
  ASSERT_TRUE(conn.connect("127.0.0.1", uint16_t(port), 2000ms));
  auto w = conn.handshake("binary-test", 2000ms);
  ASSERT_TRUE(w) << w.error();
  EXPECT_EQ(w->server_name, version_line);
  posecast::proto::ControlRequest stats;
  stats.type = posecast::proto::RequestType::kStats;
  ASSERT_TRUE(conn.send_request(stats));
  auto st = conn.await_reply("stats", 2000ms, [](const posecast::client::Message&) {});
  ASSERT_TRUE(st) << st.error();
  EXPECT_EQ((*st)["version"], POSECAST_PROJECT_VERSION);
  EXPECT_EQ((*st)["git_commit"], commit);
  kill(c.pid, SIGTERM);
  EXPECT_EQ(wait_exit(c.pid, 3000ms), 0);
  fclose(c.out);
}

namespace {

std::vector<std::string> read_lines(const std::string& path) {
  std::ifstream in(path);
  std::vector<std::string> lines;
  for (std::string l; std::getline(in, l);) lines.push_back(l);
  return lines;
}

// Runs a server with --log-format `format` and stats every 0.2 s; one client
// connects as "log-test", asks for `stats`, and leaves. Returns the stderr
// lines and, through `reply`, the stats reply.
std::vector<std::string> run_logged_session(const std::string& format, nlohmann::json& reply) {
  const std::string err = ::testing::TempDir() + "/server_log_" + format + ".txt";
  Child c = spawn({POSECAST_SERVER_BIN, "--port", "0", "--http-port", "off", "--demo", "1", "--stats", "0.2", "--log-format", format},
                  err);
  char line[256] = {};
  EXPECT_NE(fgets(line, sizeof line, c.out), nullptr);
  unsigned port = 0;
  EXPECT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << "stdout's first line stays the listening line: " << line;
  {
    posecast::client::Connection conn;
    EXPECT_TRUE(conn.connect("127.0.0.1", uint16_t(port), 2000ms));
    EXPECT_TRUE(conn.handshake("log-test", 2000ms));
    posecast::proto::ControlRequest stats;
    stats.type = posecast::proto::RequestType::kStats;
    EXPECT_TRUE(conn.send_request(stats));
    auto st = conn.await_reply("stats", 2000ms, [](const posecast::client::Message&) {});
    EXPECT_TRUE(st) << st.error();
    if (st) reply = *st;
  }
  // The disconnect, then at least one stats line after it.
  for (int i = 0; i < 300; ++i) {
    const auto lines = read_lines(err);
    const auto d = std::find_if(lines.begin(), lines.end(), [](const std::string& l) { return l.find("disconnect") != l.npos; });
    if (d != lines.end() && std::find_if(d, lines.end(), [](const std::string& l) { return l.find("stats") != l.npos; }) != lines.end())
      break;
    std::this_thread::sleep_for(10ms);
  }
  kill(c.pid, SIGTERM);
  EXPECT_EQ(wait_exit(c.pid, 3000ms), 0);
  EXPECT_EQ(fgets(line, sizeof line, c.out), nullptr) << "stdout holds nothing but the listening line: " << line;
  fclose(c.out);
  return read_lines(err);
}

const std::regex kTimestamp(R"(\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}\.\d{3}Z)");

}  // namespace

// Issue 16: every stderr line is a log line with a UTC timestamp, a level and
// an event; JSON lines parse; connects and disconnects name the peer and the
// client (and the reason); stats lines hold what the `stats` reply holds.
TEST(ServerBinary, JsonLogLinesParseAndCarryTheEvents) {
  nlohmann::json reply;
  const auto lines = run_logged_session("json", reply);
  ASSERT_FALSE(lines.empty());
  std::map<std::string, std::vector<nlohmann::json>> by_event;
  for (const std::string& l : lines) {
    const auto j = nlohmann::json::parse(l, nullptr, false);
    ASSERT_FALSE(j.is_discarded()) << "not JSON: " << l;
    ASSERT_TRUE(j.is_object()) << l;
    ASSERT_TRUE(j.contains("ts") && j["ts"].is_string() && std::regex_match(j["ts"].get<std::string>(), kTimestamp)) << l;
    EXPECT_TRUE(std::set<std::string>({"info", "warn", "error"}).count(j.value("level", ""))) << l;
    ASSERT_TRUE(j.contains("event") && j["event"].is_string()) << l;
    by_event[j["event"]].push_back(j);
  }
  ASSERT_EQ(by_event["connect"].size(), 1u);
  const auto& connect = by_event["connect"][0];
  EXPECT_EQ(connect["client"], "log-test");
  EXPECT_EQ(connect["peer"].get<std::string>().rfind("127.0.0.1:", 0), 0u) << connect;
  ASSERT_EQ(by_event["disconnect"].size(), 1u);
  const auto& disconnect = by_event["disconnect"][0];
  EXPECT_EQ(disconnect["client"], "log-test");
  EXPECT_EQ(disconnect["peer"], connect["peer"]);
  EXPECT_EQ(disconnect["reason"], "peer closed");
  ASSERT_FALSE(by_event["stats"].empty());
  std::set<std::string> reply_keys, line_keys;
  for (const auto& [k, v] : reply.items()) reply_keys.insert(k);
  for (const char* k : {"type", "id"}) reply_keys.erase(k);  // what makes it a reply
  for (const auto& [k, v] : by_event["stats"].back().items()) line_keys.insert(k);
  for (const char* k : {"ts", "level", "event"}) line_keys.erase(k);
  EXPECT_EQ(line_keys, reply_keys);
  EXPECT_EQ(by_event["serving"].size(), 1u);
  EXPECT_EQ(by_event["stopped"].size(), 1u);
}

TEST(ServerBinary, TextLogLinesStartWithTimestampAndLevel) {
  nlohmann::json reply;
  const auto lines = run_logged_session("text", reply);
  ASSERT_FALSE(lines.empty());
  const std::regex head(R"((\d{4}-\d{2}-\d{2}T\d{2}:\d{2}:\d{2}\.\d{3}Z) (info|warn|error) ([a-z_]+)( .*)?)");
  int connects = 0, disconnects = 0;
  for (const std::string& l : lines) {
    std::smatch m;
    ASSERT_TRUE(std::regex_match(l, m, head)) << l;
    if (m[3] == "connect") {
      ++connects;
      EXPECT_NE(l.find(" client=log-test"), l.npos) << l;
      EXPECT_NE(l.find(" peer=127.0.0.1:"), l.npos) << l;
    }
    if (m[3] == "disconnect") {
      ++disconnects;
      EXPECT_NE(l.find(" reason=\"peer closed\""), l.npos) << l;
    }
  }
  EXPECT_EQ(connects, 1);
  EXPECT_EQ(disconnects, 1);
}
