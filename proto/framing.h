#pragma once
// Message framing: u32 body_length, u16 type, u16 reserved, body.
#include <span>

#include "proto/byte_io.h"
#include "proto/result.h"

namespace posecast::proto {

void write_header(ByteWriter& w, MessageType type, uint32_t body_length);
// Checks the type, the reserved field and body_length <= max_body (callers
// pass the smallest limit they accept, e.g. kMaxControlBytes on the server).
Result<MessageHeader> read_header(std::span<const std::byte> bytes, std::size_t max_body = kMaxBodyBytes);

// A whole message (header + body) from a buffer that holds at least one:
// splits it, or says kTruncated when more bytes are needed.
struct SplitMessage {
  MessageHeader header;
  std::span<const std::byte> body;
  std::size_t total = 0;  // header + body bytes
};
Result<SplitMessage> split_message(std::span<const std::byte> bytes, std::size_t max_body = kMaxBodyBytes);

}  // namespace posecast::proto
