// The HTTP/WebSocket endpoint in-process on 127.0.0.1 port 0, under the
// conditions of the TCP tests: a WebSocket client gets the same stream as a
// TCP one (one protocol message per binary WebSocket message); a
// never-reading WebSocket client does not change a TCP client's cadence and
// is disconnected; garbage gets the same error and close as on TCP; the HTTP
// endpoints serve the scene's avatars and metrics and refuse paths outside
// the scene, oversized requests, bodies, bad methods and foreign origins.
// Every test is bounded in time and stops by itself.
#include <sys/socket.h>

#include <chrono>
#include <map>
#include <cstring>
#include <regex>
#include <thread>

#include <boost/asio/connect.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core/flat_buffer.hpp>
#include <boost/beast/websocket.hpp>
#include <fmt/format.h>
#include <gtest/gtest.h>

#include "anim/rig_document.h"
#include "client/connection.h"
#include "client/stream_decoder.h"
#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "proto/pose_frame.h"
#include "server/corked_stream.h"
#include "tests/support/http_exchange.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace std::chrono_literals;
namespace asio = boost::asio;
namespace beast = boost::beast;
namespace websocket = beast::websocket;
using test::TestServer;
using test::body_of;
using test::http_exchange;
using test::set_receive_timeout;
using test::status_line;

namespace {

// Every blocking read in these tests gives up after this: a failing test
// fails, it never hangs.
constexpr auto kReadTimeout = test::kHttpReadTimeout;

std::vector<std::byte> hello_message() {
  std::vector<std::byte> b(proto::kHeaderBytes + 64);
  proto::Hello h;
  h.client_name = "ws-test";
  b.resize(*proto::encode(h, b));
  return b;
}

std::vector<std::byte> control_message(const std::string& json) {
  std::vector<std::byte> b(proto::kHeaderBytes + json.size());
  b.resize(*proto::encode_control(json, b));
  return b;
}

// A WebSocket client of /stream, blocking, with a receive timeout.
class WsClient {
 public:
  // Opens the connection and the WebSocket; the handshake's error, if any.
  beast::error_code open(uint16_t port, const std::string& origin = "", int receive_buffer = 0) {
    beast::error_code ec;
    asio::ip::tcp::socket& s = ws_.next_layer();
    s.open(asio::ip::tcp::v4(), ec);
    if (receive_buffer) s.set_option(asio::socket_base::receive_buffer_size(receive_buffer), ec);
    s.connect({asio::ip::make_address("127.0.0.1"), port}, ec);
    if (ec) return ec;
    set_receive_timeout(s, kReadTimeout);
    ws_.set_option(websocket::stream_base::decorator([origin](websocket::request_type& req) {
      if (!origin.empty()) req.set(beast::http::field::origin, origin);
    }));
    ws_.binary(true);
    ws_.handshake(response_, fmt::format("127.0.0.1:{}", port), "/stream", ec);
    return ec;
  }
  const websocket::response_type& response() const { return response_; }
  beast::error_code send(std::span<const std::byte> bytes) {
    beast::error_code ec;
    ws_.write(asio::buffer(bytes.data(), bytes.size()), ec);
    return ec;
  }
  beast::error_code send_text(std::string_view text) {
    beast::error_code ec;
    ws_.text(true);
    ws_.write(asio::buffer(text.data(), text.size()), ec);
    ws_.binary(true);
    return ec;
  }
  // The next message: exactly one protocol message per WebSocket message.
  tl::expected<client::Message, beast::error_code> read() {
    buffer_.clear();
    beast::error_code ec;
    ws_.read(buffer_, ec);
    if (ec) return tl::unexpected(ec);
    EXPECT_TRUE(ws_.got_binary());
    const auto data = buffer_.cdata();
    const std::span<const std::byte> bytes(static_cast<const std::byte*>(data.data()), data.size());
    auto split = proto::split_message(bytes);
    EXPECT_TRUE(split);
    if (!split) return tl::unexpected(beast::error_code(asio::error::invalid_argument));
    EXPECT_EQ(split->total, bytes.size()) << "one protocol message per WebSocket message";
    return client::Message{split->header.type, split->body};
  }
  // Reads past frames until a CONTROL reply; returns its JSON.
  nlohmann::json await_control() {
    for (int i = 0; i < 10000; ++i) {
      auto m = read();
      if (!m) return {{"read_error", m.error().message()}};
      if (m->type == proto::MessageType::kControl) return nlohmann::json::parse(proto::control_text(m->body));
    }
    return {};
  }
  websocket::stream<asio::ip::tcp::socket>& stream() { return ws_; }

 private:
  asio::io_context io_;
  websocket::stream<asio::ip::tcp::socket> ws_{io_};
  beast::flat_buffer buffer_;
  websocket::response_type response_;
};

// HELLO, WELCOME: a WebSocket client ready for requests.
void welcome(WsClient& c, uint16_t port) {
  ASSERT_FALSE(c.open(port));
  ASSERT_FALSE(c.send(hello_message()));
  auto m = c.read();
  ASSERT_TRUE(m);
  ASSERT_EQ(m->type, proto::MessageType::kWelcome);
  proto::Welcome w;
  ASSERT_TRUE(proto::decode(m->body, w));
}

// One raw HTTP exchange: sends `request`, returns everything until the server closes.
}  // namespace

TEST(WebSocket, StreamsTheSameMessagesAsTcp) {
  TestServer s(2, 60, {}, 1024, true);
  ASSERT_NE(s.http_port, 0);
  WsClient c;
  welcome(c, s.http_port);
  ASSERT_FALSE(c.send(control_message(R"({"type":"list","id":1})")));
  const auto list = c.await_control();
  EXPECT_EQ(list["type"], "avatars");
  EXPECT_EQ(list["id"], 1);
  EXPECT_EQ(list["total"], 2);
  ASSERT_FALSE(c.send(control_message(R"({"type":"subscribe","id":2,"avatars":"*","encoding":"TRS_Q","space":"local"})")));
  client::StreamDecoder dec;
  std::map<uint32_t, std::vector<uint32_t>> sequences;
  bool replied = false;
  for (int i = 0; i < 2000 && (sequences.size() < 2 || sequences.begin()->second.size() < 60 ||
                               sequences.rbegin()->second.size() < 60);
       ++i) {
    auto m = c.read();
    ASSERT_TRUE(m) << m.error().message();
    if (m->type == proto::MessageType::kControl) {
      const auto reply = nlohmann::json::parse(proto::control_text(m->body));
      EXPECT_EQ(reply["type"], "subscribed") << reply.dump();
      replied = true;
      continue;
    }
    auto f = dec.handle(*m);
    ASSERT_TRUE(f) << f.error();
    if (*f) sequences[(*f)->header.avatar_id].push_back((*f)->header.sequence);
  }
  EXPECT_TRUE(replied);
  ASSERT_EQ(sequences.size(), 2u);
  for (const auto& [id, seq] : sequences) {
    ASSERT_GE(seq.size(), 60u);
    for (std::size_t i = 1; i < seq.size(); ++i) EXPECT_EQ(seq[i], seq[i - 1] + 1) << "avatar " << id;
  }
}

// --io-threads 2 (issue 14 item 2): WebSocket batches stay on the I/O
// thread's asynchronous write while the TCP clients' go to the writers'
// shares; admitted WebSocket, TCP, TCP, every client gets both avatars'
// frames in sequence, every gap counted as a drop.
TEST(WebSocket, StreamsBesideTcpClientsWithWriterThreads) {
  TestServer s(2, 60, [](server::ServerOptions& o) {
    o.http_port = 0;
    o.io_threads = 2;
  });
  WsClient ws;
  welcome(ws, s.http_port);
  ASSERT_FALSE(ws.send(control_message(R"({"type":"subscribe","avatars":"*","encoding":"TRS_Q","space":"local"})")));
  std::vector<client::Connection> tcp(2);
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars = {true, {}};
  for (auto& c : tcp) {
    ASSERT_TRUE(c.connect("127.0.0.1", s.port, 2000ms));
    ASSERT_TRUE(c.handshake("ws-beside-tcp", 2000ms));
    ASSERT_TRUE(c.send_request(sub));
  }
  constexpr std::size_t kFrames = 30;
  std::vector<std::map<uint32_t, std::vector<uint32_t>>> sequences(3);  // WebSocket, then the TCP clients
  const auto enough = [&](const auto& seq) {
    return seq.size() == 2 && seq.begin()->second.size() >= kFrames && seq.rbegin()->second.size() >= kFrames;
  };
  const auto record = [](std::map<uint32_t, std::vector<uint32_t>>& seq, const client::Message& m) {
    if (m.type != proto::MessageType::kPose) return;
    auto h = proto::decode_pose_header(m.body);
    ASSERT_TRUE(h);
    seq[h->avatar_id].push_back(h->sequence);
  };
  const auto deadline = std::chrono::steady_clock::now() + 5s;
  const auto all = [&] { return enough(sequences[0]) && enough(sequences[1]) && enough(sequences[2]); };
  while (std::chrono::steady_clock::now() < deadline && !all()) {
    if (!enough(sequences[0])) {
      auto m = ws.read();
      ASSERT_TRUE(m) << m.error().message();
      record(sequences[0], *m);
    }
    for (std::size_t c = 0; c < tcp.size(); ++c) {
      if (enough(sequences[c + 1])) continue;
      if (auto m = tcp[c].read(200ms)) record(sequences[c + 1], *m);
    }
  }
  uint64_t gaps = 0;
  for (std::size_t c = 0; c < sequences.size(); ++c) {
    ASSERT_TRUE(enough(sequences[c])) << "client " << c;
    for (const auto& [id, seq] : sequences[c])
      for (std::size_t i = 1; i < seq.size(); ++i) {
        const auto step = int32_t(seq[i] - seq[i - 1]);
        EXPECT_GT(step, 0) << "client " << c << " avatar " << id;
        if (step > 0) gaps += uint64_t(step - 1);
      }
  }
  EXPECT_LE(gaps, s.app->stats().dropped_frames.load());
}

TEST(WebSocket, NeverReadingClientDoesNotDisturbATcpClientAndIsDisconnected) {
  server::SessionConfig cfg;
  cfg.limits.write_timeout = 1500ms;
  TestServer s(8, 60, cfg, 1024, true);
  WsClient stalled;
  ASSERT_FALSE(stalled.open(s.http_port, "", 4096));
  ASSERT_FALSE(stalled.send(hello_message()));
  ASSERT_FALSE(stalled.send(
      control_message(R"({"type":"subscribe","avatars":"*","encoding":"MAT43_F32","space":"model"})")));
  client::Connection good;
  ASSERT_TRUE(good.connect("127.0.0.1", s.port, 2000ms));
  ASSERT_TRUE(good.handshake("good", 2000ms));
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars = proto::AvatarSelector{false, {"demo-0"}};
  sub.encoding = proto::Encoding::kTrsQ;
  sub.space = proto::Space::kLocal;
  ASSERT_TRUE(good.send_request(sub));
  client::StreamDecoder dec;
  std::vector<uint32_t> seq;
  std::vector<std::chrono::steady_clock::time_point> arrivals;
  const auto deadline = std::chrono::steady_clock::now() + 6s;
  while (seq.size() < 150 && std::chrono::steady_clock::now() < deadline) {  // 2.5 s at 60 Hz: past the stall limit
    auto m = good.read(200ms);
    if (!m) continue;
    auto f = dec.handle(*m);
    ASSERT_TRUE(f);
    if (*f) seq.push_back((*f)->header.sequence), arrivals.push_back(std::chrono::steady_clock::now());
  }
  ASSERT_GE(seq.size(), 150u);
  for (std::size_t i = 1; i < seq.size(); ++i) EXPECT_EQ(seq[i], seq[i - 1] + 1);
  EXPECT_NEAR(std::chrono::duration<double>(arrivals.back() - arrivals[10]).count() / double(arrivals.size() - 11),
              1.0 / 60, 0.1 / 60);
  // The stalled WebSocket client was closed: draining it ends in an error, not a timeout.
  bool closed = false;
  for (int i = 0; i < 100000; ++i) {
    auto m = stalled.read();
    if (!m) {
      closed = m.error() != beast::error_code(asio::error::would_block) &&
               m.error() != beast::error_code(asio::error::try_again);
      break;
    }
  }
  EXPECT_TRUE(closed);
}

TEST(WebSocket, GarbageGetsTheTcpErrorThenAClose) {
  TestServer s(1, 60, {}, 1024, true);
  auto expect_error_then_close = [&](auto send, const std::string& code, bool handshake) {
    WsClient bad;
    if (handshake) welcome(bad, s.http_port);
    else ASSERT_FALSE(bad.open(s.http_port));
    send(bad);
    const auto reply = bad.await_control();
    EXPECT_EQ(reply.value("type", ""), "error") << reply.dump();
    EXPECT_EQ(reply.value("code", ""), code) << reply.dump();
    auto after = bad.read();
    ASSERT_FALSE(after);
    EXPECT_EQ(after.error(), websocket::error::closed) << after.error().message();  // a clean WebSocket close
  };
  auto raw = [](std::string bytes) {
    return [bytes](WsClient& c) {
      std::vector<std::byte> b(bytes.size());
      std::memcpy(b.data(), bytes.data(), bytes.size());
      ASSERT_FALSE(c.send(b));
    };
  };
  expect_error_then_close(raw(std::string("\xff\xff\xff\x7f\x03\x00\x00\x00", 8)), "protocol_error", true);  // 2 GB body
  expect_error_then_close(raw(std::string("\x04\x00\x00\x00\x05\x00\x00\x00" "abcd", 12)), "protocol_error", true);
  expect_error_then_close(raw(std::string("GET / HTTP/1.1\r\n\r\n")), "protocol_error", false);  // not our framing
  // Two messages in one WebSocket message: each must carry exactly one.
  {
    auto two = hello_message();
    const auto second = hello_message();
    two.insert(two.end(), second.begin(), second.end());
    expect_error_then_close([&](WsClient& c) { ASSERT_FALSE(c.send(two)); }, "protocol_error", false);
  }
  expect_error_then_close([](WsClient& c) { ASSERT_FALSE(c.send_text(R"({"type":"list"})")); }, "protocol_error", true);
  expect_error_then_close(raw(std::string("\x02\x00\x00\x00\x03\x00\x00\x00{}", 10)), "bad_hello", false);  // CONTROL first
  {  // Over the control limit: Beast fails the WebSocket with close code 1009.
    WsClient big;
    welcome(big, s.http_port);
    std::vector<std::byte> huge(proto::kHeaderBytes + proto::kMaxControlBytes + 1);
    (void)big.send(huge);
    auto after = big.read();
    ASSERT_FALSE(after);
    EXPECT_EQ(big.stream().reason().code, websocket::close_code::too_big);
  }
}

TEST(WebSocket, UpgradesFromForeignOriginsAreRefused) {
  TestServer s(1, 60, {}, 1024, true);
  WsClient foreign;
  EXPECT_TRUE(foreign.open(s.http_port, "http://evil.example"));
  EXPECT_EQ(foreign.response().result(), beast::http::status::forbidden);
  WsClient same;  // the viewer's page, served from this host
  EXPECT_FALSE(same.open(s.http_port, fmt::format("http://127.0.0.1:{}", s.http_port)));
  const std::string plain = test::http_get(s.http_port, "/stream");
  EXPECT_EQ(status_line(plain), "HTTP/1.1 426 Upgrade Required");
}

TEST(Http, AvatarsListAndFilesAndMetrics) {
  TestServer s(3, 60, {}, 1024, true);
  const std::string list = test::http_get(s.http_port, "/avatars");
  ASSERT_EQ(status_line(list), "HTTP/1.1 200 OK") << list;
  const auto j = nlohmann::json::parse(body_of(list));
  EXPECT_EQ(j["total"], 3);
  EXPECT_EQ(j["avatars"][2]["name"], "demo-2");
  EXPECT_EQ(nlohmann::json::parse(body_of(test::http_get(s.http_port, "/avatars?offset=2")))["avatars"][0]["name"], "demo-2");
  EXPECT_EQ(status_line(test::http_get(s.http_port, "/avatars?offset=x")), "HTTP/1.1 400 Bad Request");

  // The built-in avatar is the file make-avatar writes, byte for byte.
  const std::string glb = test::http_get(s.http_port, "/avatars/demo-1.glb");
  ASSERT_EQ(status_line(glb), "HTTP/1.1 200 OK");
  EXPECT_NE(glb.find("Content-Type: model/gltf-binary"), std::string::npos);
  const auto expected = anim::write_glb(anim::make_demo_humanoid());
  const std::string body = body_of(glb);
  ASSERT_EQ(body.size(), expected.size());
  EXPECT_EQ(std::memcmp(body.data(), expected.data(), expected.size()), 0);

  WsClient viewer;  // one WebSocket client, counted by transport
  welcome(viewer, s.http_port);
  const std::string metrics = body_of(test::http_get(s.http_port, "/metrics"));
  for (const char* line : {"# TYPE posecast_tick_seconds histogram", "posecast_tick_seconds_bucket{le=\"+Inf\"} ",
                           "posecast_clients{transport=\"ws\"} 1\n", "posecast_clients{transport=\"tcp\"} 0\n",
                           "posecast_avatars 3\n", "posecast_tick_threads 1\n", "# TYPE posecast_ticks_total counter", "posecast_late_ticks_total ",
                           "posecast_tick_avatars_taken_over_total 0\n",
                           "posecast_dropped_frames_total ", "process_resident_memory_bytes "})
    EXPECT_NE(metrics.find(line), std::string::npos) << line << "\n" << metrics;
  EXPECT_TRUE(std::regex_search(metrics, std::regex(std::string("\nposecast_build_info\\{version=\"") +
                                                      std::regex_replace(POSECAST_PROJECT_VERSION, std::regex("\\."), "\\.") +
                                                      "\",commit=\"([0-9a-f]{7,}|unknown)\"\\} 1\n")))
      << metrics;
}

TEST(Http, RefusesPathsOutsideTheSceneBadMethodsAndOversizedRequests) {
  TestServer s(1, 60, {}, 1024, true);
  for (const char* target : {"/avatars/demo-1.glb", "/avatars/..%2F..%2Fetc%2Fpasswd.glb", "/avatars/%2Fetc%2Fpasswd.glb",
                             "/../CMakeLists.txt", "/server/main.cpp", "/test/posecast.test.js", "/package.json",
                             "/avatars/demo-0.gltf", "/avatars/demo-0%00.glb"}) {
    const std::string st = status_line(test::http_get(s.http_port, target));
    EXPECT_TRUE(st == "HTTP/1.1 404 Not Found" || st == "HTTP/1.1 400 Bad Request") << target << ": " << st;
  }
  EXPECT_EQ(status_line(test::http_get(s.http_port, "/avatars/demo-0.glb")), "HTTP/1.1 200 OK");
  const std::string post = http_exchange(s.http_port, "POST /avatars HTTP/1.1\r\nHost: x\r\nContent-Length: 0\r\n\r\n");
  EXPECT_EQ(status_line(post), "HTTP/1.1 405 Method Not Allowed");
  EXPECT_NE(post.find("Allow: GET, HEAD"), std::string::npos);
  const std::string body = http_exchange(s.http_port, "GET /avatars HTTP/1.1\r\nHost: x\r\nContent-Length: 5\r\n\r\nhello");
  EXPECT_EQ(status_line(body), "HTTP/1.1 413 Payload Too Large");
  const std::string huge = test::http_get(s.http_port, "/avatars", fmt::format("X-Pad: {}\r\n", std::string(server::kMaxHttpHeaderBytes, 'a')));
  EXPECT_EQ(status_line(huge), "HTTP/1.1 431 Request Header Fields Too Large");
  EXPECT_EQ(status_line(http_exchange(s.http_port, "GARBAGE\r\n\r\n")), "HTTP/1.1 400 Bad Request");
  const std::string head = http_exchange(s.http_port, "HEAD /avatars/demo-0.glb HTTP/1.1\r\nHost: x\r\nConnection: close\r\n\r\n");
  EXPECT_EQ(status_line(head), "HTTP/1.1 200 OK");
  EXPECT_EQ(body_of(head), "");
  // The server still serves after all of that.
  EXPECT_EQ(status_line(test::http_get(s.http_port, "/avatars")), "HTTP/1.1 200 OK");
}

// The frames the server writes itself, against RFC 6455 §5.7's examples of
// unmasked binary frames: 256 bytes (16-bit length), 64 KiB (64-bit length),
// and a 5-byte one (7-bit length), all in one write.
TEST(WebSocket, BatchedFramesMatchTheRfcExamples) {
  asio::io_context io;
  asio::ip::tcp::acceptor acceptor(io, {asio::ip::make_address("127.0.0.1"), 0});
  asio::ip::tcp::socket reader(io);
  reader.connect(acceptor.local_endpoint());
  server::CorkedStream batch(beast::tcp_stream(acceptor.accept()));
  const std::vector<std::byte> five(5, std::byte{'a'}), small(256, std::byte{1}), big(65536, std::byte{2});
  batch.append_binary(five);
  batch.append_binary(small);
  batch.append_binary(big);
  std::size_t flushed = 0;
  batch.flush([&](const boost::system::error_code& ec, std::size_t n) {
    EXPECT_FALSE(ec);
    flushed = n;
  });
  io.run();
  const std::size_t total = (2 + 5) + (4 + 256) + (10 + 65536);
  EXPECT_EQ(flushed, total);
  std::vector<uint8_t> got(total);
  set_receive_timeout(reader, kReadTimeout);
  asio::read(reader, asio::buffer(got));
  const std::vector<uint8_t> h5 = {0x82, 0x05}, h256 = {0x82, 0x7E, 0x01, 0x00},
                             h64k = {0x82, 0x7F, 0x00, 0x00, 0x00, 0x00, 0x00, 0x01, 0x00, 0x00};
  EXPECT_TRUE(std::equal(h5.begin(), h5.end(), got.begin()));
  EXPECT_EQ(got[2], 'a');
  EXPECT_TRUE(std::equal(h256.begin(), h256.end(), got.begin() + 7));
  EXPECT_EQ(got[7 + 4], 1);
  EXPECT_TRUE(std::equal(h64k.begin(), h64k.end(), got.begin() + 7 + 260));
  EXPECT_EQ(got.back(), 2);
}
