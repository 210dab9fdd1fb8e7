#pragma once
// UDP datagrams (PROTOCOL.md §12): pose datagrams server -> client, a TRS_Q
// keyframe or a delta against a baseline frame the client acknowledged, each
// carrying one range of an avatar's nodes so that it decodes alone; and ack
// datagrams client -> server. Pure encode/decode over caller buffers: no
// sockets, no allocation.
//
// Both ends hold frames as QuantizedNode arrays (trs_q.h): the server
// quantizes a tick's pose once, the client keeps what it decoded, and a delta
// is computed and applied on those integers, so a decoded delta is bit for bit
// the TRS_Q decode of the same pose.
#include <array>
#include <span>

#include "proto/pose_frame.h"
#include "proto/result.h"
#include "proto/trs_q.h"

namespace posecast::proto {

inline constexpr uint32_t kUdpMagic = 0x55534350;         // "PCSU" as bytes 50 43 53 55
inline constexpr std::size_t kMaxDatagramBytes = 1200;    // fits the IPv6 minimum MTU (1280) with IP and UDP headers
inline constexpr std::size_t kPoseDatagramHeaderBytes = 44;
inline constexpr std::size_t kAckDatagramHeaderBytes = 20;
inline constexpr std::size_t kAckEntryBytes = 12;
inline constexpr std::size_t kMaxAcksPerDatagram = (kMaxDatagramBytes - kAckDatagramHeaderBytes) / kAckEntryBytes;
// A delta's baseline is at most this many sequences older than the frame
// (within an ack's reach, newest + 32 before it): the frame and its baselines
// then fill a ring of 32, a power of two, so slots stay distinct across the
// u32 wrap. Older baselines are not kept; the server sends a keyframe instead.
inline constexpr uint16_t kMaxBaselineAge = 31;
static_assert(kMaxAcksPerDatagram == 98);
// The pose datagram carries POSE flags in one byte (PROTOCOL.md §12): a POSE
// flag above bit 7 needs a new datagram layout first.
static_assert(kKnownPoseFlags <= 0xFF);
// Interpolated frames (fill) are never datagrams: a UDP client interpolates
// in its own jitter buffer (PROTOCOL.md §12).
constexpr bool datagram_flags_valid(uint16_t flags) {
  return pose_flags_valid(flags) && (flags & kPoseFlagInterpolated) == 0;
}
static_assert(kMaxBaselineAge <= 0xFF);
static_assert(kAckDatagramHeaderBytes + kMaxAcksPerDatagram * kAckEntryBytes <= kMaxDatagramBytes);

enum class DatagramKind : uint8_t { kPose = 1, kAck = 2 };

struct PoseDatagramHeader {
  uint64_t token = 0;  // the client's UDP token (PROTOCOL.md §12)
  uint32_t avatar_id = 0;
  uint32_t sequence = 0;  // as POSE: per avatar, +1 per produced frame, wraps
  uint64_t tick = 0;
  uint16_t clip = 0;
  Encoding encoding = Encoding::kTrsQ;  // kTrsQ (keyframe) or kDelta
  uint16_t baseline_age = 0;            // delta: sequence - baseline sequence, 1..kMaxBaselineAge; keyframe: 0 (a u8 on the wire)
  float sample_time = 0;
  uint16_t node_count = 0;  // the avatar's nodes (local space); the range below is part of them
  uint16_t range_first = 0, range_count = 0;
  uint16_t flags = 0;  // POSE flags (kPoseFlag*, PROTOCOL.md §6), a u8 on the wire
  WorldTransform world{};  // with kPoseFlagRootMoved: in every range's datagram, right after the header

  uint32_t baseline_sequence() const { return sequence - baseline_age; }
  bool root_moved() const { return (flags & kPoseFlagRootMoved) != 0; }
  std::size_t payload_offset() const { return kPoseDatagramHeaderBytes + (root_moved() ? kWorldTransformBytes : 0); }
};

struct NodeRange {
  uint16_t first = 0, count = 0;
};

// Nodes per datagram: as many as fit kMaxDatagramBytes after the header and
// a world transform block (so that the ranges do not depend on the flags)
// when every one takes its largest delta code. An avatar's nodes split into ranges of this size
// (the last one shorter), the same for keyframes and deltas.
uint16_t datagram_range_nodes(const QuantizationInfo& q);
uint16_t datagram_range_count(const PoseLayout& layout);
NodeRange datagram_range(const PoseLayout& layout, uint16_t index);
// The index of a range that decode_pose_datagram_header accepted.
inline uint16_t datagram_range_index(const PoseLayout& layout, const PoseDatagramHeader& h) {
  return uint16_t(h.range_first / datagram_range_nodes(layout.quantization));
}

// `current` and `baseline` hold all node_count nodes; `baseline` is ignored
// for a keyframe. The range is h.range_first/range_count, which must be one of
// datagram_range's.
std::size_t measure_pose_datagram(const PoseLayout& layout, const PoseDatagramHeader& h,
                                  std::span<const QuantizedNode> current, std::span<const QuantizedNode> baseline);
Result<std::size_t> encode_pose_datagram(const PoseLayout& layout, const PoseDatagramHeader& h,
                                         std::span<const QuantizedNode> current, std::span<const QuantizedNode> baseline,
                                         std::span<std::byte> out);
// The magic and kind of any datagram (the first 5 bytes).
Result<DatagramKind> decode_datagram_kind(std::span<const std::byte> datagram);
// Header fields only, each checked on its own: no layout needed (a receiver
// looks up the token, avatar and baseline with it).
Result<PoseDatagramHeader> decode_pose_datagram_header(std::span<const std::byte> datagram);
// Writes out[range_first .. range_first + range_count): a keyframe from its
// bytes, a delta from its bytes and baseline (all node_count nodes; empty:
// kNoBaseline). out holds node_count nodes and may not alias baseline.
Result<PoseDatagramHeader> decode_pose_datagram(const PoseLayout& layout, std::span<const std::byte> datagram,
                                                std::span<const QuantizedNode> baseline,
                                                std::span<QuantizedNode> out);

// A POSE TRS_Q body (local space) as the integers its entries carry: how a
// sender turns the frame the tick encoded once into a datagram frame without
// quantizing again. out holds node_count nodes.
Result<PoseHeader> decode_pose_quantized(const PoseLayout& layout, std::span<const std::byte> body,
                                         std::span<QuantizedNode> out);

// Per avatar: the newest complete frame the client holds, and bit i set when it
// also holds newest - 1 - i (Fiedler's ack bitfield).
struct AckEntry {
  uint32_t avatar_id = 0;
  uint32_t newest = 0;
  uint32_t bits = 0;
  bool operator==(const AckEntry&) const = default;
};

struct AckDatagram {
  uint64_t token = 0;
  uint32_t packet_sequence = 0;  // +1 per ack datagram the client sends; the server drops replays
  uint16_t count = 0;            // entries used; 0 = only "here I am" (binds the endpoint)
  std::array<AckEntry, kMaxAcksPerDatagram> entries{};
};

std::size_t measure(const AckDatagram& m);
Result<std::size_t> encode(const AckDatagram& m, std::span<std::byte> out);
Result<void> decode(std::span<const std::byte> datagram, AckDatagram& m);

}  // namespace posecast::proto
