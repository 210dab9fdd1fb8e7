#include "proto/udp_datagram.h"

#include <cmath>

#include "proto/bit_io.h"
#include "proto/byte_io.h"
#include "proto/world_block.h"

namespace posecast::proto {

namespace {

// The variable-length delta code of one field (PROTOCOL.md §12): a unary
// prefix picks the class. Short classes hold the zigzagged difference; the
// last holds the new value itself, so no difference ever needs more than the
// field's own width plus three bits.
constexpr unsigned kSmallBits = 4, kMediumBits = 8;
constexpr uint32_t kSmallLimit = 1u << kSmallBits;                   // z in [1, 16]
constexpr uint32_t kMediumLimit = kSmallLimit + (1u << kMediumBits);  // z in [17, 272]
constexpr unsigned kMaxPrefixBits = 3;

constexpr std::size_t max_delta_entry_bits(const QuantizationInfo& q) {
  // mask bit, flags_changed bit, flags, then every field in its escape class
  return 1 + 1 + kFlagBits + 3 * (kMaxPrefixBits + q.rotation_bits) + 3 * (kMaxPrefixBits + q.translation_bits) +
         3 * (kMaxPrefixBits + kHalfBits);
}

uint32_t zigzag(int64_t d) { return d >= 0 ? uint32_t(2 * d) : uint32_t(-2 * d - 1); }
int64_t unzigzag(uint32_t z) { return (z & 1) ? -int64_t(z >> 1) - 1 : int64_t(z >> 1); }

template <typename Sink>
void put_delta(Sink& out, uint32_t value, uint32_t base, unsigned width) {
  const uint32_t z = zigzag(int64_t(value) - int64_t(base));
  if (z == 0) {
    out.put(0b0, 1);
  } else if (z <= kSmallLimit) {
    out.put(0b01, 2);
    out.put(z - 1, kSmallBits);
  } else if (z <= kMediumLimit) {
    out.put(0b011, 3);
    out.put(z - kSmallLimit - 1, kMediumBits);
  } else {
    out.put(0b111, 3);
    out.put(value, width);
  }
}

// Reads one field coded against base; the result must fit width bits.
bool get_delta(BitReader& in, uint32_t base, unsigned width, uint32_t& value, ProtoError& error) {
  uint32_t prefix = 0, bit;
  while (prefix < kMaxPrefixBits) {
    if (!in.get(1, bit)) return error = ProtoError::kTruncated, false;
    if (!bit) break;
    ++prefix;
  }
  uint32_t z;
  switch (prefix) {
    case 0: value = base; return true;
    case 1:
      if (!in.get(kSmallBits, z)) return error = ProtoError::kTruncated, false;
      z += 1;
      break;
    case 2:
      if (!in.get(kMediumBits, z)) return error = ProtoError::kTruncated, false;
      z += kSmallLimit + 1;
      break;
    default:
      if (!in.get(width, value)) return error = ProtoError::kTruncated, false;
      return true;
  }
  const int64_t v = int64_t(base) + unzigzag(z);
  if (v < 0 || v > int64_t((1ull << width) - 1)) return error = ProtoError::kOutOfRange, false;
  value = uint32_t(v);
  return true;
}

template <typename Sink>
void put_field(Sink& out, bool comparable, uint32_t value, uint32_t base, unsigned width) {
  if (comparable) put_delta(out, value, base, width);
  else out.put(value, width);
}

bool get_field(BitReader& in, bool comparable, uint32_t base, unsigned width, uint32_t& value, ProtoError& error) {
  if (comparable) return get_delta(in, base, width, value, error);
  if (!in.get(width, value)) return error = ProtoError::kTruncated, false;
  return true;
}

// A changed entry: whether the flags changed (then the new flags), then each
// field the new entry carries, as a delta where the baseline's field means the
// same thing (same largest component; translation or scale present in both),
// else in full.
template <typename Sink>
void put_changed_entry(Sink& out, const QuantizationInfo& q, const QuantizedNode& n, const QuantizedNode& b) {
  const bool flags_changed = n.flags != b.flags;
  out.put(uint32_t(flags_changed), 1);
  if (flags_changed) out.put(n.flags, kFlagBits);
  const bool same_largest = n.largest() == b.largest();
  for (int k = 0; k < 3; ++k) put_field(out, same_largest, n.rotation[k], b.rotation[k], q.rotation_bits);
  if (n.has_translation())
    for (int k = 0; k < 3; ++k)
      put_field(out, b.has_translation(), n.translation[k], b.translation[k], q.translation_bits);
  if (n.has_scale())
    for (int k = 0; k < 3; ++k) put_field(out, b.has_scale(), n.scale[k], b.scale[k], kHalfBits);
}

bool get_changed_entry(BitReader& in, const QuantizationInfo& q, const QuantizedNode& b, QuantizedNode& n,
                       ProtoError& error) {
  uint32_t flags_changed, v;
  if (!in.get(1, flags_changed)) return error = ProtoError::kTruncated, false;
  n = {};
  n.flags = b.flags;
  if (flags_changed) {
    if (!in.get(kFlagBits, v)) return error = ProtoError::kTruncated, false;
    n.flags = uint8_t(v);
  }
  const bool same_largest = n.largest() == b.largest();
  for (int k = 0; k < 3; ++k)
    if (!get_field(in, same_largest, b.rotation[k], q.rotation_bits, n.rotation[k], error)) return false;
  if (n.has_translation())
    for (int k = 0; k < 3; ++k)
      if (!get_field(in, b.has_translation(), b.translation[k], q.translation_bits, n.translation[k], error)) return false;
  if (n.has_scale())
    for (int k = 0; k < 3; ++k) {
      if (!get_field(in, b.has_scale(), b.scale[k], kHalfBits, v, error)) return false;
      n.scale[k] = uint16_t(v);
    }
  return true;
}

template <typename Sink>
void put_payload(Sink& out, const QuantizationInfo& q, const PoseDatagramHeader& h,
                 std::span<const QuantizedNode> current, std::span<const QuantizedNode> baseline) {
  const auto nodes = current.subspan(h.range_first, h.range_count);
  if (h.encoding == Encoding::kTrsQ) {
    for (const QuantizedNode& n : nodes) write_trs_q_entry(out, q, n);
    return;
  }
  const auto base = baseline.subspan(h.range_first, h.range_count);
  for (uint16_t i = 0; i < h.range_count; ++i) out.put(uint32_t(nodes[i] != base[i]), 1);
  for (uint16_t i = 0; i < h.range_count; ++i)
    if (nodes[i] != base[i]) put_changed_entry(out, q, nodes[i], base[i]);
}

bool is_range(const PoseLayout& layout, uint16_t first, uint16_t count) {
  const uint16_t per = datagram_range_nodes(layout.quantization);
  return first % per == 0 && first < layout.node_count && count == std::min<uint32_t>(per, layout.node_count - first);
}

// Encoder-side checks shared by measure and encode.
bool encodable(const PoseLayout& layout, const PoseDatagramHeader& h, std::span<const QuantizedNode> current,
               std::span<const QuantizedNode> baseline) {
  const bool delta = h.encoding == Encoding::kDelta;
  return (h.encoding == Encoding::kTrsQ || delta) && datagram_flags_valid(h.flags) &&
         (delta ? h.baseline_age >= 1 && h.baseline_age <= kMaxBaselineAge : h.baseline_age == 0) &&
         h.node_count == layout.node_count && current.size() == layout.node_count &&
         (!delta || baseline.size() == layout.node_count) && is_range(layout, h.range_first, h.range_count);
}

}  // namespace

uint16_t datagram_range_nodes(const QuantizationInfo& q) {
  return uint16_t((kMaxDatagramBytes - kPoseDatagramHeaderBytes - kWorldTransformBytes) * 8 / max_delta_entry_bits(q));
}
static_assert((kMaxDatagramBytes - kPoseDatagramHeaderBytes - kWorldTransformBytes) * 8 /
                  max_delta_entry_bits({.rotation_bits = kMaxRotationBits, .translation_bits = kMaxTranslationBits}) >=
              32, "even the widest quantization fits 32 nodes a datagram");
static_assert(kMaxWireNodes / 32 <= 32, "an avatar has at most 32 ranges (a client tracks them in a u32)");

uint16_t datagram_range_count(const PoseLayout& layout) {
  const uint16_t per = datagram_range_nodes(layout.quantization);
  return uint16_t((layout.node_count + per - 1) / per);
}

NodeRange datagram_range(const PoseLayout& layout, uint16_t index) {
  const uint16_t per = datagram_range_nodes(layout.quantization);
  const uint32_t first = uint32_t(index) * per;
  if (first >= layout.node_count) return {};
  return {uint16_t(first), uint16_t(std::min<uint32_t>(per, layout.node_count - first))};
}

std::size_t measure_pose_datagram(const PoseLayout& layout, const PoseDatagramHeader& h,
                                  std::span<const QuantizedNode> current, std::span<const QuantizedNode> baseline) {
  if (!encodable(layout, h, current, baseline)) return 0;
  BitCounter bits;
  put_payload(bits, layout.quantization, h, current, baseline);
  return h.payload_offset() + bits.finish();
}

Result<std::size_t> encode_pose_datagram(const PoseLayout& layout, const PoseDatagramHeader& h,
                                         std::span<const QuantizedNode> current, std::span<const QuantizedNode> baseline,
                                         std::span<std::byte> out) {
  if (!encodable(layout, h, current, baseline)) return Fail(ProtoError::kBadCount);
  ByteWriter w(out.first(std::min(out.size(), kMaxDatagramBytes)));
  w.u32(kUdpMagic);
  w.u8(uint8_t(DatagramKind::kPose));
  w.u8(uint8_t(h.encoding));
  w.u8(uint8_t(h.baseline_age));
  w.u8(uint8_t(h.flags));
  w.u64(h.token);
  w.u32(h.avatar_id);
  w.u32(h.sequence);
  w.u64(h.tick);
  w.u16(h.clip);
  w.u16(h.node_count);
  w.f32(h.sample_time);
  w.u16(h.range_first);
  w.u16(h.range_count);
  if (h.root_moved()) write_world_block(w, h.world);
  if (!w.ok()) return Fail(ProtoError::kTooLarge);
  BitWriter bw(w.buffer().subspan(w.size()));
  put_payload(bw, layout.quantization, h, current, baseline);
  const std::size_t bytes = bw.finish();
  if (!bw.ok()) return Fail(ProtoError::kTooLarge);
  return w.size() + bytes;
}

Result<DatagramKind> decode_datagram_kind(std::span<const std::byte> datagram) {
  ByteReader r(datagram);
  uint32_t magic;
  uint8_t kind;
  if (!r.u32(magic) || !r.u8(kind)) return Fail(ProtoError::kTruncated);
  if (magic != kUdpMagic) return Fail(ProtoError::kBadMagic);
  if (kind != uint8_t(DatagramKind::kPose) && kind != uint8_t(DatagramKind::kAck)) return Fail(ProtoError::kUnknownType);
  if (datagram.size() > kMaxDatagramBytes) return Fail(ProtoError::kTooLarge);
  return DatagramKind(kind);
}

Result<PoseDatagramHeader> decode_pose_datagram_header(std::span<const std::byte> datagram) {
  auto kind = decode_datagram_kind(datagram);
  if (!kind) return Fail(kind.error());
  if (*kind != DatagramKind::kPose) return Fail(ProtoError::kUnknownType);
  ByteReader r(datagram.subspan(5));
  PoseDatagramHeader h;
  uint8_t enc, age, flags;
  if (!r.u8(enc) || !r.u8(age) || !r.u8(flags) || !r.u64(h.token) || !r.u32(h.avatar_id) || !r.u32(h.sequence) ||
      !r.u64(h.tick) || !r.u16(h.clip) || !r.u16(h.node_count) || !r.f32(h.sample_time) || !r.u16(h.range_first) ||
      !r.u16(h.range_count))
    return Fail(ProtoError::kTruncated);
  if (enc != uint8_t(Encoding::kTrsQ) && enc != uint8_t(Encoding::kDelta)) return Fail(ProtoError::kUnsupportedEncoding);
  h.encoding = Encoding(enc);
  h.baseline_age = age;
  h.flags = flags;
  if (!datagram_flags_valid(h.flags)) return Fail(ProtoError::kBadReserved);
  if (h.encoding == Encoding::kTrsQ ? h.baseline_age != 0 : h.baseline_age < 1 || h.baseline_age > kMaxBaselineAge)
    return Fail(ProtoError::kOutOfRange);
  if (h.node_count == 0 || h.node_count > kMaxWireNodes) return Fail(ProtoError::kBadCount);
  if (h.range_count == 0 || uint32_t(h.range_first) + h.range_count > h.node_count) return Fail(ProtoError::kOutOfRange);
  if (!std::isfinite(h.sample_time)) return Fail(ProtoError::kNonFinite);
  if (h.root_moved()) {
    auto world = read_world_block(r);
    if (!world) return Fail(world.error());
    h.world = *world;
  }
  return h;
}

Result<PoseDatagramHeader> decode_pose_datagram(const PoseLayout& layout, std::span<const std::byte> datagram,
                                                std::span<const QuantizedNode> baseline,
                                                std::span<QuantizedNode> out) {
  auto hr = decode_pose_datagram_header(datagram);
  if (!hr) return hr;
  const PoseDatagramHeader h = *hr;
  if (h.node_count != layout.node_count || out.size() != layout.node_count) return Fail(ProtoError::kBadCount);
  if (!is_range(layout, h.range_first, h.range_count)) return Fail(ProtoError::kOutOfRange);
  if (layout.clip_count > 0 && h.clip >= layout.clip_count && h.clip != kLiveClip) return Fail(ProtoError::kOutOfRange);
  const bool delta = h.encoding == Encoding::kDelta;
  if (delta && baseline.empty()) return Fail(ProtoError::kNoBaseline);
  if (delta && baseline.size() != layout.node_count) return Fail(ProtoError::kBadCount);
  const std::span<const std::byte> payload = datagram.subspan(h.payload_offset());
  const auto nodes = out.subspan(h.range_first, h.range_count);
  BitReader br(payload);
  const QuantizationInfo& q = layout.quantization;
  if (!delta) {
    for (QuantizedNode& n : nodes)
      if (!read_trs_q_entry(br, q, n)) return Fail(ProtoError::kTruncated);
  } else {
    const auto base = baseline.subspan(h.range_first, h.range_count);
    // The mask is at most 32 bits a word; nodes are written after all of it.
    uint32_t changed[kMaxWireNodes / 32] = {};
    for (uint16_t i = 0; i < h.range_count; ++i) {
      uint32_t bit;
      if (!br.get(1, bit)) return Fail(ProtoError::kTruncated);
      changed[i / 32] |= bit << (i % 32);
    }
    ProtoError error = ProtoError::kTruncated;
    for (uint16_t i = 0; i < h.range_count; ++i) {
      if (!(changed[i / 32] >> (i % 32) & 1u)) {
        nodes[i] = base[i];
      } else if (!get_changed_entry(br, q, base[i], nodes[i], error)) {
        return Fail(error);
      }
    }
  }
  if (br.bytes_consumed() != payload.size()) return Fail(ProtoError::kTrailingBytes);
  if (!finite_scales(nodes)) return Fail(ProtoError::kNonFinite);
  return h;
}

Result<PoseHeader> decode_pose_quantized(const PoseLayout& layout, std::span<const std::byte> body,
                                         std::span<QuantizedNode> out) {
  auto h = decode_pose_header(body);
  if (!h) return h;
  if (h->encoding != Encoding::kTrsQ) return Fail(ProtoError::kUnsupportedEncoding);
  if (h->count != layout.node_count || out.size() < h->count) return Fail(ProtoError::kBadCount);
  BitReader br(body.subspan(h->payload_offset()));
  for (uint16_t i = 0; i < h->count; ++i)
    if (!read_trs_q_entry(br, layout.quantization, out[i])) return Fail(ProtoError::kTruncated);
  if (br.bytes_consumed() != body.size() - h->payload_offset()) return Fail(ProtoError::kTrailingBytes);
  return h;
}

std::size_t measure(const AckDatagram& m) {
  return kAckDatagramHeaderBytes + std::size_t(std::min<std::size_t>(m.count, kMaxAcksPerDatagram)) * kAckEntryBytes;
}

Result<std::size_t> encode(const AckDatagram& m, std::span<std::byte> out) {
  if (m.count > kMaxAcksPerDatagram) return Fail(ProtoError::kBadCount);
  ByteWriter w(out);
  w.u32(kUdpMagic);
  w.u8(uint8_t(DatagramKind::kAck));
  w.u8(0);
  w.u16(m.count);
  w.u64(m.token);
  w.u32(m.packet_sequence);
  for (uint16_t i = 0; i < m.count; ++i) {
    w.u32(m.entries[i].avatar_id);
    w.u32(m.entries[i].newest);
    w.u32(m.entries[i].bits);
  }
  if (!w.ok()) return Fail(ProtoError::kTooLarge);
  return w.size();
}

Result<void> decode(std::span<const std::byte> datagram, AckDatagram& m) {
  auto kind = decode_datagram_kind(datagram);
  if (!kind) return Fail(kind.error());
  if (*kind != DatagramKind::kAck) return Fail(ProtoError::kUnknownType);
  ByteReader r(datagram.subspan(5));
  uint8_t reserved;
  if (!r.u8(reserved) || !r.u16(m.count) || !r.u64(m.token) || !r.u32(m.packet_sequence)) return Fail(ProtoError::kTruncated);
  if (reserved != 0) return Fail(ProtoError::kBadReserved);
  if (m.count > kMaxAcksPerDatagram) return Fail(ProtoError::kBadCount);
  if (r.remaining() < std::size_t(m.count) * kAckEntryBytes) return Fail(ProtoError::kTruncated);
  if (r.remaining() > std::size_t(m.count) * kAckEntryBytes) return Fail(ProtoError::kTrailingBytes);
  for (uint16_t i = 0; i < m.count; ++i) r.u32(m.entries[i].avatar_id), r.u32(m.entries[i].newest), r.u32(m.entries[i].bits);
  return {};
}

}  // namespace posecast::proto
