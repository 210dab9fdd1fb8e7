#pragma once
// HELLO (client -> server) and WELCOME (server -> client).
#include <span>
#include <string>

#include "proto/result.h"

namespace posecast::proto {

struct Hello {
  uint16_t version_min = kProtocolVersion;
  uint16_t version_max = kProtocolVersion;
  std::string client_name;
};

struct Welcome {
  uint16_t version = kProtocolVersion;
  uint16_t tick_hz = 30;
  uint64_t server_id = 0;
  uint64_t server_time_us = 0;  // server steady clock at send, microseconds since its start
  uint64_t tick = 0;            // the server tick number at send
  std::string server_name;
};

// Encoders write the whole message (header + body) and return its size.
std::size_t measure(const Hello& m);
std::size_t measure(const Welcome& m);
Result<std::size_t> encode(const Hello& m, std::span<std::byte> out);
Result<std::size_t> encode(const Welcome& m, std::span<std::byte> out);
// Decoders take the body only (after split_message).
Result<void> decode(std::span<const std::byte> body, Hello& m);
Result<void> decode(std::span<const std::byte> body, Welcome& m);

// The version both sides speak, or kUnsupportedVersion.
Result<uint16_t> negotiate_version(const Hello& h);

}  // namespace posecast::proto
