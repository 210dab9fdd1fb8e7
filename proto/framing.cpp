#include "proto/framing.h"

namespace posecast::proto {

void write_header(ByteWriter& w, MessageType type, uint32_t body_length) {
  w.u32(body_length);
  w.u16(uint16_t(type));
  w.u16(0);
}

Result<MessageHeader> read_header(std::span<const std::byte> bytes, std::size_t max_body) {
  ByteReader r(bytes);
  uint32_t length;
  uint16_t type, reserved;
  if (!r.u32(length) || !r.u16(type) || !r.u16(reserved)) return Fail(ProtoError::kTruncated);
  if (type < uint16_t(MessageType::kHello) || type > uint16_t(MessageType::kPose)) return Fail(ProtoError::kUnknownType);
  if (reserved != 0) return Fail(ProtoError::kBadReserved);
  if (length > max_body || length > kMaxBodyBytes) return Fail(ProtoError::kTooLarge);
  return MessageHeader{length, MessageType(type)};
}

Result<SplitMessage> split_message(std::span<const std::byte> bytes, std::size_t max_body) {
  auto h = read_header(bytes, max_body);
  if (!h) return Fail(h.error());
  if (bytes.size() - kHeaderBytes < h->body_length) return Fail(ProtoError::kTruncated);
  return SplitMessage{*h, bytes.subspan(kHeaderBytes, h->body_length), kHeaderBytes + h->body_length};
}

}  // namespace posecast::proto
