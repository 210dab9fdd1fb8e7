// The bare bound (posecast-loadtest --bare-server) outlives clients that go
// while frames are being written to them, and exits cleanly on SIGTERM.
// It died of SIGPIPE (exit status 141) in `--bare` runs of 3,500 and 4,000
// clients: a write to a connection whose peer had closed and then reset it
// (EPIPE) raises SIGPIPE, and a fleet's clients closing at the end of a run
// made many such writes before the server read their ends of stream. The
// test cannot time that race from outside, so it sends the SIGPIPE such a
// write raises, beside a client that resets its connection.
#include <arpa/inet.h>
#include <netinet/in.h>
#include <signal.h>
#include <sys/socket.h>
#include <sys/wait.h>
#include <unistd.h>

#include <chrono>
#include <cstdio>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "proto/control.h"
#include "proto/handshake.h"
#include "proto/wire.h"

using namespace posecast;

namespace {

void send_all(int fd, std::span<const std::byte> bytes) {
  ASSERT_EQ(::send(fd, bytes.data(), bytes.size(), MSG_NOSIGNAL), ssize_t(bytes.size()));
}

TEST(BareServer, AClientThatResetsItsConnectionDoesNotStopIt) {
  int out[2];
  ASSERT_EQ(::pipe(out), 0);
  const pid_t pid = ::fork();
  if (pid == 0) {
    ::dup2(out[1], 1);
    ::close(out[0]);
    ::execl(POSECAST_LOADTEST_BIN, POSECAST_LOADTEST_BIN, "--bare-server", "--avatars", "4", "--hz", "240", (char*)nullptr);
    ::_exit(127);
  }
  ::close(out[1]);
  FILE* lines = ::fdopen(out[0], "r");
  char line[128] = {};
  unsigned port = 0;
  ASSERT_NE(std::fgets(line, sizeof line, lines), nullptr);
  ASSERT_EQ(std::sscanf(line, "listening on 127.0.0.1:%u", &port), 1) << line;

  // Two clients subscribe to every avatar; one then resets its connection
  // (SO_LINGER 0: an RST, after which the server's writes fail).
  std::vector<std::byte> hello(256);
  hello.resize(*proto::encode(proto::Hello{1, 1, "bare-test"}, hello));
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars.all = true;
  const std::string text = proto::to_json_text(sub);
  std::vector<std::byte> control(proto::kHeaderBytes + text.size());
  control.resize(*proto::encode_control(text, control));
  int clients[2];
  for (int& fd : clients) {
    fd = ::socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_port = htons(uint16_t(port));
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    ASSERT_EQ(::connect(fd, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    send_all(fd, hello);
    send_all(fd, control);
  }
  std::byte first[64];
  for (int fd : clients) ASSERT_GT(::recv(fd, first, sizeof first, 0), 0);  // WELCOME, then frames
  const linger reset{.l_onoff = 1, .l_linger = 0};
  ASSERT_EQ(::setsockopt(clients[0], SOL_SOCKET, SO_LINGER, &reset, sizeof reset), 0);
  ::close(clients[0]);
  // About 50 ticks of writes to the reset connection (the first fails with
  // ECONNRESET) and to the other client.
  std::this_thread::sleep_for(std::chrono::milliseconds(200));
  ::kill(pid, SIGPIPE);  // what a write with EPIPE raises
  std::this_thread::sleep_for(std::chrono::milliseconds(50));
  int status = 0;
  EXPECT_EQ(::waitpid(pid, &status, WNOHANG), 0) << "the bare server exited, status " << status;
  std::byte more[4096];
  EXPECT_GT(::recv(clients[1], more, sizeof more, 0), 0);  // the other client still gets frames
  ::kill(pid, SIGTERM);
  ASSERT_EQ(::waitpid(pid, &status, 0), pid);
  EXPECT_TRUE(WIFEXITED(status)) << "status " << status;
  EXPECT_EQ(WEXITSTATUS(status), 0);
  ::close(clients[1]);
  std::fclose(lines);
}

}  // namespace
