// The client's typed errors: the exit code each one maps to (CONVENTIONS.md
// 11, written out here as a table), which ones --reconnect retries, the
// reconnect backoff against its closed form, and the codes a Connection
// returns for what a peer on 127.0.0.1 does (refuse, stay silent, close,
// send a bad header, send a CONTROL error). The peer writes its bytes by hand
// from PROTOCOL.md §2, not with proto's encoders.
#include <netinet/in.h>
#include <sys/socket.h>
#include <unistd.h>

#include <array>
#include <chrono>
#include <cstring>
#include <functional>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "client/backoff.h"
#include "client/client_error.h"
#include "client/connection.h"

using namespace posecast;
using namespace posecast::client;
using namespace std::chrono_literals;

TEST(ClientError, ExitCodes) {
  struct Row {
    ClientErrorCode code;
    int exit;       // CONVENTIONS.md 11: 1 a check failed, 2 usage, input or connection error
    bool retried;   // --reconnect tries again
  };
  for (const Row& r : {Row{ClientErrorCode::kTimeout, 2, true}, Row{ClientErrorCode::kConnect, 2, true},
                       Row{ClientErrorCode::kClosed, 2, true}, Row{ClientErrorCode::kIo, 2, true},
                       Row{ClientErrorCode::kProtocol, 1, false}, Row{ClientErrorCode::kBadReply, 1, false},
                       Row{ClientErrorCode::kServerError, 2, false}, Row{ClientErrorCode::kNoAvatars, 2, false}}) {
    EXPECT_EQ(exit_code_for(r.code), r.exit) << to_string(r.code);
    EXPECT_EQ(is_connection_lost(r.code), r.retried) << to_string(r.code);
  }
}

TEST(Backoff, DoublesFromTheFirstDelayToTheCapWithJitter) {
  for (uint64_t seed = 1; seed <= 20; ++seed) {
    Backoff b(seed);
    // Nominal delays 100, 200, 400, ..., capped at 5000 ms; each wait in [d/2, d].
    int64_t nominal = 100;
    for (int attempt = 0; attempt < 12; ++attempt) {
      const int64_t w = b.next().count();
      EXPECT_GE(w, nominal / 2) << "seed " << seed << " attempt " << attempt;
      EXPECT_LE(w, nominal) << "seed " << seed << " attempt " << attempt;
      nominal = std::min<int64_t>(nominal * 2, 5000);
    }
    b.reset();
    const int64_t w = b.next().count();
    EXPECT_GE(w, 50);
    EXPECT_LE(w, 100);
  }
  // Jitter: two clients that lost the same server wait different times.
  Backoff a(1), c(2);
  bool differ = false;
  for (int i = 0; i < 8; ++i) differ |= a.next() != c.next();
  EXPECT_TRUE(differ);
}

namespace {

// A one-connection TCP peer on 127.0.0.1 port 0 that runs `script` on the
// accepted socket in a thread of its own.
class Peer {
 public:
  explicit Peer(std::function<void(int)> script) {
    listen_fd_ = socket(AF_INET, SOCK_STREAM, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    EXPECT_EQ(bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a), 0);
    EXPECT_EQ(listen(listen_fd_, 1), 0);
    socklen_t len = sizeof a;
    getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len);
    port_ = ntohs(a.sin_port);
    thread_ = std::thread([this, script] {
      const int fd = accept(listen_fd_, nullptr, nullptr);
      if (fd < 0) return;
      script(fd);
      close(fd);
    });
  }
  ~Peer() {
    shutdown(listen_fd_, SHUT_RDWR);  // ends an accept that never got a client
    thread_.join();
    close(listen_fd_);
  }
  uint16_t port() const { return port_; }

 private:
  int listen_fd_;
  uint16_t port_ = 0;
  std::thread thread_;
};

// PROTOCOL.md §2: u32 body_length, u16 type, u16 reserved, little-endian.
std::string header(uint32_t body_length, uint16_t type, uint16_t reserved = 0) {
  std::string h(8, '\0');
  for (int i = 0; i < 4; ++i) h[i] = char(body_length >> (8 * i));
  h[4] = char(type), h[5] = char(type >> 8), h[6] = char(reserved), h[7] = char(reserved >> 8);
  return h;
}

void send_all(int fd, const std::string& s) { ASSERT_EQ(send(fd, s.data(), s.size(), 0), ssize_t(s.size())); }

// Waits for the client to close its end (bounded), so the peer's thread ends.
void drain(int fd) {
  timeval tv{2, 0};
  setsockopt(fd, SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
  char buf[256];
  while (recv(fd, buf, sizeof buf, 0) > 0) {
  }
}

}  // namespace

TEST(ConnectionErrors, RefusedConnectIsKConnect) {
  uint16_t port;
  {
    Peer gone([](int) {});
    port = gone.port();
    Connection c;  // let the peer accept and finish, then it closes its listener
    ASSERT_TRUE(c.connect("127.0.0.1", port, 2000ms));
  }
  Connection c;
  auto r = c.connect("127.0.0.1", port, 2000ms);
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, ClientErrorCode::kConnect) << r.error();
}

TEST(ConnectionErrors, SilenceIsKTimeoutAndACloseIsKClosed) {
  Peer peer([](int fd) {
    std::this_thread::sleep_for(300ms);
    shutdown(fd, SHUT_WR);
    drain(fd);
  });
  Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", peer.port(), 2000ms));
  auto quiet = c.read(50ms);
  ASSERT_FALSE(quiet);
  EXPECT_EQ(quiet.error().code, ClientErrorCode::kTimeout) << quiet.error();
  auto closed = c.read(2000ms);
  ASSERT_FALSE(closed);
  EXPECT_EQ(closed.error().code, ClientErrorCode::kClosed) << closed.error();
  c.close();
}

TEST(ConnectionErrors, BadHeaderIsKProtocolWithTheDecoderError) {
  Peer peer([](int fd) {
    send_all(fd, header(0, 3, /*reserved=*/7));
    drain(fd);
  });
  Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", peer.port(), 2000ms));
  auto m = c.read(2000ms);
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code, ClientErrorCode::kProtocol) << m.error();
  EXPECT_EQ(m.error().proto, proto::ProtoError::kBadReserved) << m.error();
  c.close();
}

TEST(ConnectionErrors, ControlErrorReplyIsKServerErrorWithTheWireCode) {
  const std::string body = R"({"type":"error","id":1,"code":"unknown_avatar","message":"no avatar \"x\""})";
  Peer peer([&](int fd) {
    send_all(fd, header(uint32_t(body.size()), 3) + body);
    drain(fd);
  });
  Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", peer.port(), 2000ms));
  auto r = c.await_reply("subscribed", 2000ms, [](const Message&) {});
  ASSERT_FALSE(r);
  EXPECT_EQ(r.error().code, ClientErrorCode::kServerError) << r.error();
  EXPECT_EQ(r.error().server_code, "unknown_avatar");
  c.close();
}

TEST(ConnectionErrors, ACutOffMessageIsKIoNotATimeoutToRetry) {
  // A header promising 100 bytes, then 10 and silence: the stream cannot be
  // resumed, so the read must not look like "nothing yet".
  Peer peer([](int fd) {
    send_all(fd, header(100, 5) + std::string(10, '\0'));
    drain(fd);
  });
  Connection c;
  ASSERT_TRUE(c.connect("127.0.0.1", peer.port(), 2000ms));
  auto m = c.read(100ms);
  ASSERT_FALSE(m);
  EXPECT_EQ(m.error().code, ClientErrorCode::kIo) << m.error();
  c.close();
}
