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

#include "client/client_error.h"
#include "proto/control.h"
#include "proto/handshake.h"

namespace posecast::client {

using Millis = std::chrono::milliseconds;

ClientError protocol_error(std::string_view what, proto::ProtoError e);
// A CONTROL error reply {"type":"error","code":…,"message":…} as a kServerError.
ClientError server_error(const nlohmann::json& reply);

struct Message {
  proto::MessageType type;
  std::span<const std::byte> body;  // valid until the next read
};

class Connection {
 public:
  Connection();
  ClientResult<void> connect(const std::string& host, uint16_t port, Millis timeout);
  ClientResult<proto::Welcome> handshake(const std::string& client_name, Millis timeout);
  ClientResult<void> send_request(const proto::ControlRequest& r);
  ClientResult<void> send_raw(std::span<const std::byte> bytes);
  // The next message, or an error (kTimeout when nothing came in time).
  ClientResult<Message> read(Millis timeout);
  // Reads until a CONTROL reply of `type` arrives (an error reply is a
  // kServerError); other messages are passed to `other`.
  template <typename F>
  ClientResult<nlohmann::json> await_reply(std::string_view type, Millis timeout, F&& other);
  void set_receive_buffer(int bytes);
  void close();
  int native_handle();

 private:
  ClientResult<void> read_exact(std::byte* p, std::size_t n, std::chrono::steady_clock::time_point deadline);

  boost::asio::io_context io_;
  boost::asio::ip::tcp::socket socket_;
  std::vector<std::byte> buffer_;
  int64_t next_id_ = 1;
};

template <typename F>
ClientResult<nlohmann::json> Connection::await_reply(std::string_view type, Millis timeout, F&& other) {
  const auto deadline = std::chrono::steady_clock::now() + timeout;
  for (;;) {
    const auto left = std::chrono::duration_cast<Millis>(deadline - std::chrono::steady_clock::now());
    if (left.count() <= 0) return ClientFail(ClientError{ClientErrorCode::kTimeout, "timeout waiting for " + std::string(type)});
    auto m = read(left);
    if (!m) return ClientFail(std::move(m.error()));
    if (m->type == proto::MessageType::kControl) {
      auto j = proto::parse_reply(proto::control_text(m->body));
      if (!j) return ClientFail(protocol_error("bad reply", j.error()));
      if ((*j)["type"] == "error") return ClientFail(server_error(*j));
      if ((*j)["type"] == type) return *j;
    }
    other(*m);
  }
}

}  // namespace posecast::client
