#pragma once
// TRS_Q entries as integers (PROTOCOL.md §6 "TRS_Q"): what the bit stream of
// one entry carries, before packing. POSE's TRS_Q payload and the UDP
// datagrams (§12: keyframes and deltas) share these, so a delta decoded
// against its baseline gives bit for bit the pose that TRS_Q gives.
#include <cstddef>
#include <cstdint>
#include <new>
#include <span>

#include "anim/math.h"
#include "proto/bit_io.h"
#include "proto/quantize.h"
#include "proto/skeleton_message.h"

namespace posecast::proto {

inline constexpr unsigned kHalfBits = 16;

// One entry's fields. flags holds the entry's first four bits as TRS_Q writes
// them: bit 0 has_translation, bit 1 has_scale, bits 2-3 largest. Fields an
// entry does not carry are 0, so two entries are the same pose exactly when
// they compare equal.
struct QuantizedNode {
  uint8_t flags = 0;
  uint32_t rotation[3] = {};     // smallest three, R bits each
  uint32_t translation[3] = {};  // B bits each, 0 unless has_translation
  uint16_t scale[3] = {};        // binary16, 0 unless has_scale
  bool operator==(const QuantizedNode&) const = default;

  bool has_translation() const { return flags & 1u; }
  bool has_scale() const { return flags & 2u; }
  uint32_t largest() const { return flags >> 2 & 3u; }
};

inline constexpr unsigned kFlagBits = 4;

// Nodes on the stack for the POSE codec, which quantizes or reads a frame in
// chunks; not initialised, because the quantizer and the entry reader write
// every field of each node they hand back, and zeroing 32 nodes (1,152
// bytes) per frame took a tenth of a demo frame's encode. An array of
// std::byte creates the nodes in it (QuantizedNode is an aggregate, so of
// implicit-lifetime type).
struct QuantizedChunk {
  static constexpr uint16_t kNodes = 32;
  QuantizedNode* nodes() { return std::launder(reinterpret_cast<QuantizedNode*>(storage_)); }

  // The size of the chunk that starts `left` nodes before the frame's end:
  // kNodes, but never leaving a last chunk smaller than the widest SIMD
  // block while the frame has one. A last chunk of fewer goes through padded
  // copies: kNodes at a time left the 64-joint rig's 66 nodes a chunk of two,
  // a tenth of its encode.
  static constexpr uint16_t kWidestBlock = 8;  // the AVX2 kernels' (trs_q.cpp)
  static_assert(kNodes >= 2 * kWidestBlock);  // a chunk cut short still holds a block
  static constexpr uint16_t size_at(uint16_t left) {
    if (left <= kNodes) return left;
    return left - kNodes < kWidestBlock ? kNodes - kWidestBlock : kNodes;
  }

 private:
  alignas(QuantizedNode) std::byte storage_[kNodes * sizeof(QuantizedNode)];
};

// Per-frame constants of the translation codec (no division per joint).
struct FixedScales {
  double scale[3], lo[3], steps;  // double: see encode_fixed_scaled
  explicit FixedScales(const QuantizationInfo& q);
};

// The encoder's side: the rest translation is sent as "no translation", a
// unit scale as "no scale" (PROTOCOL.md §6).
QuantizedNode quantize_node(const QuantizationInfo& q, const FixedScales& f, const anim::Transform& t, anim::Vec3 rest);
// quantize_node for nodes [0, out.size()): out[i] == quantize_node(q, f,
// locals[i], rest[i]) bit for bit on every input (tested), four nodes at a
// time on the SSE2 path and eight on AVX2 (anim::simd_path()); only carried
// scales are converted per node. The scalar loop in a POSECAST_SIMD_REF
// build. locals and rest hold at least out.size() entries.
void quantize_nodes(const QuantizationInfo& q, const FixedScales& f, std::span<const anim::Transform> locals,
                    std::span<const anim::Vec3> rest, std::span<QuantizedNode> out);
// The decoder's side. Scales may decode to infinity or NaN: callers reject
// those as non_finite.
anim::Transform dequantize_node(const QuantizationInfo& q, const QuantizedNode& n, anim::Vec3 rest);

// dequantize_node for nodes [0, nodes.size()): out[i] == dequantize_node(q,
// nodes[i], rest[i]) bit for bit on every input (tested), four or eight
// nodes at a time as quantize_nodes; with denormals not flushed (the default
// MXCSR, which nothing here changes: subnormal binary16 scales go through
// subnormal floats). rest and out hold at least nodes.size() entries.
// Returns finite_scales(nodes), found in the same vector code.
[[nodiscard]] bool dequantize_nodes(const QuantizationInfo& q, std::span<const QuantizedNode> nodes, std::span<const anim::Vec3> rest,
                      std::span<anim::Transform> out);

// False when a carried scale is a binary16 infinity or NaN (its exponent all
// ones): what the decoder rejects as non_finite, on the integers before they
// are decoded. No branch per node.
inline bool finite_scales(std::span<const QuantizedNode> nodes) {
  bool finite = true;
  for (const QuantizedNode& n : nodes)
    for (uint16_t s : n.scale) finite &= !n.has_scale() | ((s & 0x7C00u) != 0x7C00u);
  return finite;
}

// Bits of one TRS_Q entry, and the most any entry takes.
inline std::size_t trs_q_entry_bits(const QuantizationInfo& q, const QuantizedNode& n) {
  return kFlagBits + 3 * q.rotation_bits + (n.has_translation() ? 3 * q.translation_bits : 0) +
         (n.has_scale() ? 3 * kHalfBits : 0);
}
inline std::size_t trs_q_max_entry_bits(const QuantizationInfo& q) {
  return kFlagBits + 3 * q.rotation_bits + 3 * q.translation_bits + 3 * kHalfBits;
}

// Writes one entry in TRS_Q's bit layout into any sink with
// put_wide(value, bits <= 64) (BitWriter, BitCounter): the fields of each
// group packed into one value first (flags and rotation: 4 + 3 R <= 64
// bits; the translation when 3 B <= 64), so the sink's serial bit position
// moves at most four times, three at the default widths.
template <typename Sink>
[[gnu::always_inline]] inline void write_trs_q_entry(Sink& out, const QuantizationInfo& q, const QuantizedNode& n) {
  static_assert(kFlagBits + 3 * kMaxRotationBits <= 64 && 2 * kMaxTranslationBits <= 64);
  const unsigned r = q.rotation_bits, b = q.translation_bits;
  out.put_wide(uint64_t(n.flags) | uint64_t(n.rotation[0]) << kFlagBits | uint64_t(n.rotation[1]) << (kFlagBits + r) |
                   uint64_t(n.rotation[2]) << (kFlagBits + 2 * r),
               kFlagBits + 3 * r);
  // Joints keep or omit translation and scale from frame to frame, so these
  // branches predict well (measured faster than writing zero-width groups).
  if (n.has_translation()) {
    const uint64_t xy = uint64_t(n.translation[0]) | uint64_t(n.translation[1]) << b;
    if (3 * b <= 64) {  // the frame's width: the same way for every entry
      out.put_wide(xy | uint64_t(n.translation[2]) << (2 * b), 3 * b);
    } else {
      out.put_wide(xy, 2 * b);
      out.put_wide(n.translation[2], b);
    }
  }
  if (n.has_scale())
    out.put_wide(uint64_t(n.scale[0]) | uint64_t(n.scale[1]) << kHalfBits | uint64_t(n.scale[2]) << (2 * kHalfBits),
                 3 * kHalfBits);
}

// Reads one entry; false when the stream ends first. The fields go to
// locals first and into the node at the end: a store to its uint8_t flags
// may alias anything, and would make the reader's state reload per field.
[[gnu::always_inline]] inline bool read_trs_q_entry(BitReader& in, const QuantizationInfo& q, QuantizedNode& n) {
  constexpr unsigned kWide = BitReader::kMaxWideBits;
  static_assert(kFlagBits + kMaxRotationBits <= kWide && 2 * kMaxRotationBits <= kWide &&
                2 * kMaxTranslationBits <= kWide && 3 * kHalfBits <= kWide);
  const unsigned r = q.rotation_bits, b = q.translation_bits;
  auto low = [](uint64_t v, unsigned bits) { return uint32_t(v & ((1ull << bits) - 1)); };
  uint64_t head = 0, rotation = 0, translation = 0, translation_z = 0, scale = 0;
  // A group that fits one window is read in one (the widths are the frame's,
  // so these branches go the same way for every entry).
  bool ok;
  if (kFlagBits + 3 * r <= kWide) {
    ok = in.get_wide(kFlagBits + 3 * r, head);
    rotation = head >> (kFlagBits + r);
  } else {
    ok = in.get_wide(kFlagBits + r, head) && in.get_wide(2 * r, rotation);
  }
  const uint32_t flags = low(head, kFlagBits);
  if (ok && (flags & 1u)) {
    if (3 * b <= kWide) {
      ok = in.get_wide(3 * b, translation);
      translation_z = translation >> (2 * b);
    } else {
      ok = in.get_wide(2 * b, translation) && in.get_wide(b, translation_z);
    }
  }
  if (ok && (flags & 2u)) ok = in.get_wide(3 * kHalfBits, scale);
  if (!ok) return false;
  n.flags = uint8_t(flags);
  n.rotation[0] = low(head >> kFlagBits, r);
  n.rotation[1] = low(rotation, r);
  n.rotation[2] = low(rotation >> r, r);
  n.translation[0] = low(translation, b);
  n.translation[1] = low(translation >> b, b);
  n.translation[2] = low(translation_z, b);
  for (int k = 0; k < 3; ++k) n.scale[k] = uint16_t(scale >> (k * kHalfBits));
  return true;
}

}  // namespace posecast::proto
