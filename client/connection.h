#pragma once
// Connection: a blocking client connection with deadlines (poll(2) before
// each read), speaking the framing and the HELLO / WELCOME handshake. Reads
// go into one reusable buffer; a message larger than 1 MiB is refused from its
// header before anything is read into memory.
#include <chrono>
#include <cstdint>
#include <span>
#include <string>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/tcp.hpp>
#include <tl/expected.hpp>

#include "proto/control.h"
#include "proto/handshake.h"

namespace posecast::client {

using Millis = std::chrono::milliseconds;

struct Message {
  proto::MessageType type;
  std::span<const std::byte> body;  // valid until the next read
};

class Connection {
 public:
  Connection();
  tl::expected<void, std::string> connect(const std::string& host, uint16_t port, Millis timeout);
  tl::expected<proto::Welcome, std::string> handshake(const std::string& client_name, Millis timeout);
  tl::expected<void, std::string> send_request(const proto::ControlRequest& r);
  tl::expected<void, std::string> send_raw(std::span<const std::byte> bytes);
  // The next message, or an error ("timeout" when nothing came in time).
  tl::expected<Message, std::string> read(Millis timeout);
  // Reads until a CONTROL reply of `type` (or an error reply) arrives; other
  // messages are passed to `other`.
  template <typename F>
  tl::expected<nlohmann::json, std::string> await_reply(std::string_view type, Millis timeout, F&& other);
  void set_receive_buffer(int bytes);
  void close();
  int native_handle();

 private:
  tl::expected<void, std::string> read_exact(std::byte* p, std::size_t n, std::chrono::steady_clock::time_point deadline);

  boost::asio::io_context io_;
  boost::asio::ip::tcp::socket socket_;
  std::vector<std::byte> buffer_;
  int64_t next_id_ = 1;
};

template <typename F>
tl::expected<nlohmann::json, std::string> Connection::await_reply(std::string_view type, Millis timeout, F&& other) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = std::chrono::duration_cast<Millis>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return tl::unexpected(std::string("timeout waiting for ") + std::string(type));
    auto m = read(left);
    if (!m) return tl::unexpected(m.error());
    if (m->type == proto::MessageType::kControl) {
      auto j = proto::parse_reply(proto::control_text(m->body));
      if (!j) return tl::unexpected(std::string("bad reply: ") + std::string(proto::to_string(j.error())));
      if ((*j)["type"] == "error")
        return tl::unexpected(j->value("code", std::string("error")) + ": " + j->value("message", std::string()));
      if ((*j)["type"] == type) return *j;
    }
    other(*m);
  }
}

}  // namespace posecast::client
