// `posecast-client verify --reconnect` rides out a server killed with
// SIGKILL and restarted on the same port: exit 0, every frame counted, one
// reconnect reported, no gap across it. Without --reconnect the same kill is
// a connection error (exit 2) reported at once. The server and the client are
// the real binaries; the client's JSON summary is the thing checked.
#include <fcntl.h>
#include <signal.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <memory>
#include <optional>
#include <sstream>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>
#include <nlohmann/json.hpp>

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

pid_t spawn(const std::vector<std::string>& args, int out_fd, int err_fd) {
  const pid_t pid = fork();
  if (pid == 0) {
    dup2(out_fd, 1);
    dup2(err_fd, 2);
    std::vector<char*> argv;
    for (const auto& a : args) argv.push_back(const_cast<char*>(a.c_str()));
    argv.push_back(nullptr);
    execv(argv[0], argv.data());
    _exit(127);
  }
  return pid;
}

// The exit status of `pid` once it exits within `limit`, else nullopt (the
// child is then killed, so no test leaves a process behind).
std::optional<int> wait_exit(pid_t pid, Clock::duration limit) {
  const auto deadline = Clock::now() + limit;
  int status = 0;
  while (Clock::now() < deadline) {
    if (waitpid(pid, &status, WNOHANG) == pid) return WIFEXITED(status) ? WEXITSTATUS(status) : 128 + WTERMSIG(status);
    std::this_thread::sleep_for(10ms);
  }
  kill(pid, SIGKILL);
  waitpid(pid, &status, 0);
  return std::nullopt;
}

// posecast-server with two demo avatars; `port` 0 picks one. The port comes
// from its first stdout line (CONVENTIONS.md 11).
struct Server {
  pid_t pid = -1;
  unsigned port = 0;
  explicit Server(unsigned want_port = 0) {
    int fds[2];
    EXPECT_EQ(pipe(fds), 0);
    const int devnull = open("/dev/null", O_WRONLY);
    pid = spawn({POSECAST_SERVER_BIN, "--port", std::to_string(want_port), "--http-port", "off", "--demo", "2", "--quiet"}, fds[1], devnull);
    close(fds[1]);
    close(devnull);
    FILE* out = fdopen(fds[0], "r");
    char line[128] = {};
    EXPECT_NE(fgets(line, sizeof line, out), nullptr);
    EXPECT_EQ(sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << line;
    fclose(out);
  }
  void kill9() {
    if (pid < 0) return;
    kill(pid, SIGKILL);
    int status;
    waitpid(pid, &status, 0);
    pid = -1;
  }
  ~Server() {
    if (pid < 0) return;
    kill(pid, SIGTERM);
    wait_exit(pid, 5s);
  }
};

// A client run in the background, stdout and stderr to files.
struct Client {
  pid_t pid;
  std::string out_path, err_path;
  explicit Client(const std::string& name, const std::vector<std::string>& args) {
    const auto dir = std::filesystem::path(::testing::TempDir());
    out_path = (dir / (name + ".out")).string();
    err_path = (dir / (name + ".err")).string();
    const int out = open(out_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    const int err = open(err_path.c_str(), O_WRONLY | O_CREAT | O_TRUNC, 0644);
    std::vector<std::string> argv{POSECAST_CLIENT_BIN};
    argv.insert(argv.end(), args.begin(), args.end());
    pid = spawn(argv, out, err);
    close(out);
    close(err);
  }
  static std::string slurp(const std::string& path) {
    std::ifstream f(path);
    std::stringstream s;
    s << f.rdbuf();
    return s.str();
  }
  std::string out() const { return slurp(out_path); }
  std::string err() const { return slurp(err_path); }
};

constexpr int kFrames = 120;  // 4 s at the demo's 30 Hz: the restart falls inside

}  // namespace

TEST(Reconnect, VerifyRidesOutKillAndRestart) {
  auto server = std::make_unique<Server>();
  const unsigned port = server->port;
  ASSERT_NE(port, 0u);
  const std::string demo = (std::filesystem::path(::testing::TempDir()) / "rc_demo.glb").string();
  Client make("rc_make", {"make-avatar", demo});
  ASSERT_EQ(wait_exit(make.pid, 20s), 0);

  Client verify("rc_verify", {"verify", "--reconnect", "--frames", std::to_string(kFrames), "--json", "--timeout", "30",
                              "--against", demo, "--port", std::to_string(port)});
  std::this_thread::sleep_for(1500ms);  // about 45 frames per avatar
  server->kill9();
  std::this_thread::sleep_for(300ms);   // the client sees the loss and a refused connect or two
  server = std::make_unique<Server>(port);
  ASSERT_EQ(server->port, port);

  const auto code = wait_exit(verify.pid, 40s);
  ASSERT_TRUE(code) << "verify --reconnect did not finish\n" << verify.err();
  EXPECT_EQ(*code, 0) << verify.out() << verify.err();
  const auto j = nlohmann::json::parse(verify.out(), nullptr, false);
  ASSERT_FALSE(j.is_discarded()) << verify.out();
  EXPECT_TRUE(j["passed"].get<bool>()) << j.dump(1);
  EXPECT_EQ(j["reconnects"].get<int>(), 1) << j.dump(1);
  ASSERT_EQ(j["avatars"].size(), 2u);
  for (const auto& a : j["avatars"]) {
    EXPECT_GE(a["frames"].get<int>(), kFrames) << a.dump();
    EXPECT_EQ(a["gaps"].get<int>(), 0) << a.dump();  // the restart is a new epoch, not a gap
    EXPECT_LT(a["max_rotation_error_deg"].get<double>(), 0.01) << a.dump();  // both servers checked against the file
  }
  const std::string err = verify.err();
  EXPECT_NE(err.find("connection lost"), std::string::npos) << err;  // progress on stderr, stdout JSON only
}

TEST(Reconnect, WithoutReconnectAKilledServerIsAConnectionError) {
  Server server;
  ASSERT_NE(server.port, 0u);
  Client verify("rc_plain", {"verify", "--frames", "100000", "--timeout", "30", "--port", std::to_string(server.port)});
  std::this_thread::sleep_for(700ms);
  server.kill9();
  const auto killed = Clock::now();
  const auto code = wait_exit(verify.pid, 10s);
  ASSERT_TRUE(code) << "verify did not notice the lost server\n" << verify.err();
  EXPECT_EQ(*code, 2) << verify.err();
  EXPECT_LT(Clock::now() - killed, 2s);  // promptly, not at --timeout
  EXPECT_EQ(verify.out(), "");
}

TEST(Reconnect, RefusedConnectsAreRetriedUntilTheTimeout) {
  // Nothing listens on the port of a server that was just stopped: the
  // client retries with backoff, says so on stderr and gives up at --timeout
  // with a connection error.
  unsigned port;
  {
    Server gone;
    port = gone.port;
  }
  const auto started = Clock::now();
  Client verify("rc_refused", {"verify", "--reconnect", "--frames", "10", "--timeout", "2", "--port", std::to_string(port)});
  const auto code = wait_exit(verify.pid, 10s);
  ASSERT_TRUE(code);
  EXPECT_EQ(*code, 2);
  const auto took = Clock::now() - started;
  EXPECT_GE(took, 500ms);  // it kept trying (the first four waits add up to at least 0.75 s) ...
  EXPECT_LT(took, 4s);  // ... but --timeout bounds the whole run
  const std::string err = verify.err();
  EXPECT_NE(err.find("reconnecting in"), std::string::npos) << err;
}
