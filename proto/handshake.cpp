#include "proto/handshake.h"

#include "proto/framing.h"

namespace posecast::proto {

namespace {

template <typename Body>
Result<std::size_t> framed(MessageType type, std::size_t body_size, std::span<std::byte> out, Body body) {
  if (out.size() < kHeaderBytes + body_size) return Fail(ProtoError::kTooLarge);
  ByteWriter w(out);
  write_header(w, type, uint32_t(body_size));
  body(w);
  return w.size();
}

}  // namespace

std::size_t measure(const Hello& m) { return kHeaderBytes + 4 + 2 + 2 + 1 + m.client_name.size(); }
std::size_t measure(const Welcome& m) { return kHeaderBytes + 4 + 2 + 2 + 8 + 8 + 8 + 1 + m.server_name.size(); }

Result<std::size_t> encode(const Hello& m, std::span<std::byte> out) {
  if (!is_str8(m.client_name)) return Fail(ProtoError::kBadString);
  return framed(MessageType::kHello, measure(m) - kHeaderBytes, out, [&](ByteWriter& w) {
    w.u32(kMagic);
    w.u16(m.version_min);
    w.u16(m.version_max);
    w.str8(m.client_name);
  });
}

Result<std::size_t> encode(const Welcome& m, std::span<std::byte> out) {
  if (!is_str8(m.server_name)) return Fail(ProtoError::kBadString);
  return framed(MessageType::kWelcome, measure(m) - kHeaderBytes, out, [&](ByteWriter& w) {
    w.u32(kMagic);
    w.u16(m.version);
    w.u16(m.tick_hz);
    w.u64(m.server_id);
    w.u64(m.server_time_us);
    w.u64(m.tick);
    w.str8(m.server_name);
  });
}

Result<void> decode(std::span<const std::byte> body, Hello& m) {
  ByteReader r(body);
  uint32_t magic;
  std::string_view name;
  if (!r.u32(magic)) return Fail(ProtoError::kTruncated);
  if (magic != kMagic) return Fail(ProtoError::kBadMagic);
  if (!r.u16(m.version_min) || !r.u16(m.version_max) || !r.str8(name)) return Fail(ProtoError::kTruncated);
  if (m.version_min > m.version_max) return Fail(ProtoError::kOutOfRange);
  if (!is_utf8(name)) return Fail(ProtoError::kBadString);
  if (r.remaining()) return Fail(ProtoError::kTrailingBytes);
  m.client_name.assign(name);
  return {};
}

Result<void> decode(std::span<const std::byte> body, Welcome& m) {
  ByteReader r(body);
  uint32_t magic;
  std::string_view name;
  if (!r.u32(magic)) return Fail(ProtoError::kTruncated);
  if (magic != kMagic) return Fail(ProtoError::kBadMagic);
  if (!r.u16(m.version) || !r.u16(m.tick_hz) || !r.u64(m.server_id) || !r.u64(m.server_time_us) || !r.u64(m.tick) ||
      !r.str8(name))
    return Fail(ProtoError::kTruncated);
  if (m.version != kProtocolVersion) return Fail(ProtoError::kUnsupportedVersion);
  if (m.tick_hz == 0) return Fail(ProtoError::kOutOfRange);
  if (!is_utf8(name)) return Fail(ProtoError::kBadString);
  if (r.remaining()) return Fail(ProtoError::kTrailingBytes);
  m.server_name.assign(name);
  return {};
}

Result<uint16_t> negotiate_version(const Hello& h) {
  if (h.version_min <= kProtocolVersion && kProtocolVersion <= h.version_max) return kProtocolVersion;
  return Fail(ProtoError::kUnsupportedVersion);
}

}  // namespace posecast::proto
