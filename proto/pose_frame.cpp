#include "proto/pose_frame.h"

#include <algorithm>
#include <bit>
#include <cmath>
#include <cstring>

#include "proto/bit_io.h"
#include "proto/byte_io.h"
#include "proto/framing.h"
#include "proto/quantize.h"
#include "proto/trs_q.h"
#include "proto/world_block.h"

namespace posecast::proto {

PoseLayout PoseLayout::from(const SkeletonMessage& m) {
  PoseLayout l;
  l.node_count = uint16_t(m.nodes.size());
  l.joint_count = uint16_t(m.joints.size());
  l.clip_count = uint16_t(m.clips.size());
  l.quantization = m.quantization;
  for (const auto& n : m.nodes) l.rest_translations.push_back(n.rest.translation);
  return l;
}

bool same_layout(const PoseLayout& a, const PoseLayout& b) {
  const auto same_bits = [](const anim::Vec3& u, const anim::Vec3& v) {
    return std::bit_cast<uint32_t>(u.x) == std::bit_cast<uint32_t>(v.x) &&
           std::bit_cast<uint32_t>(u.y) == std::bit_cast<uint32_t>(v.y) &&
           std::bit_cast<uint32_t>(u.z) == std::bit_cast<uint32_t>(v.z);
  };
  const QuantizationInfo &p = a.quantization, &q = b.quantization;
  return a.node_count == b.node_count && a.joint_count == b.joint_count && a.clip_count == b.clip_count &&
         p.rotation_bits == q.rotation_bits && p.translation_bits == q.translation_bits &&
         same_bits(p.translation_min, q.translation_min) && same_bits(p.translation_max, q.translation_max) &&
         std::equal(a.rest_translations.begin(), a.rest_translations.end(), b.rest_translations.begin(),
                    b.rest_translations.end(), same_bits);
}

std::size_t max_pose_bytes(const PoseLayout& layout, Encoding e) {
  const std::size_t n = std::max(layout.node_count, layout.joint_count);
  std::size_t payload = 0;
  switch (e) {
    case Encoding::kMat43F32: payload = n * 48; break;
    case Encoding::kTrsF32: payload = n * 40; break;
    case Encoding::kTrsQ: payload = (n * trs_q_max_entry_bits(layout.quantization) + 7) / 8; break;
    case Encoding::kDelta: break;  // UDP datagrams only (udp_datagram.h)
  }
  return kHeaderBytes + kPoseHeaderBytes + kWorldTransformBytes + payload;
}

Result<std::size_t> encode_pose(const PoseLayout& layout, const PoseHeader& h, const PoseInput& in,
                                std::span<std::byte> out) {
  if (!encoding_allows(h.encoding, h.space)) return Fail(ProtoError::kUnsupportedEncoding);
  const uint16_t count = layout.entry_count(h.space);
  const bool uses_locals = h.encoding != Encoding::kMat43F32 || h.space == Space::kLocal;
  if (uses_locals ? in.locals.size() < count : in.matrices.size() < count) return Fail(ProtoError::kBadCount);
  if (layout.rest_translations.size() < layout.node_count) return Fail(ProtoError::kBadCount);
  if (out.size() < kHeaderBytes + h.payload_offset()) return Fail(ProtoError::kTooLarge);
  ByteWriter w(out);
  write_header(w, MessageType::kPose, 0);  // length patched below
  w.u32(h.avatar_id);
  w.u32(h.sequence);
  w.u64(h.tick);
  w.u16(h.clip);
  w.u8(uint8_t(h.encoding));
  w.u8(uint8_t(h.space));
  w.f32(h.sample_time);
  w.u16(count);
  w.u16(h.flags);
  if (h.root_moved()) write_world_block(w, h.world);
  std::size_t size = 0;
  if (h.encoding == Encoding::kTrsQ) {
    BitWriter bw(out.subspan(w.size()));
    const FixedScales scales(layout.quantization);
    // Quantized in chunks on the stack (quantize_nodes works four or eight nodes at a time).
    QuantizedChunk chunk;
    QuantizedNode* nodes = chunk.nodes();
    for (uint16_t i = 0, m; i < count; i += m) {
      m = QuantizedChunk::size_at(uint16_t(count - i));
      quantize_nodes(layout.quantization, scales, in.locals.subspan(i, m),
                     std::span(layout.rest_translations).subspan(i, m), std::span(nodes, m));
      bw.put_block(m * trs_q_max_entry_bits(layout.quantization), [&](auto& sink) {
        for (uint16_t k = 0; k < m; ++k) write_trs_q_entry(sink, layout.quantization, nodes[k]);
      });
    }
    const std::size_t bytes = bw.finish();
    if (!bw.ok()) return Fail(ProtoError::kTooLarge);
    size = w.size() + bytes;
  } else {
    for (uint16_t i = 0; i < count; ++i) {
      if (h.encoding == Encoding::kMat43F32) {
        float c[12];
        anim::to_columns_4x3(uses_locals ? anim::matrix_from_transform(in.locals[i]) : in.matrices[i], c);
        w.f32s(c, 12);
      } else {
        const anim::Transform& t = in.locals[i];
        const anim::Quat q = anim::canonical(t.rotation);
        const float v[10] = {t.translation.x, t.translation.y, t.translation.z, q.x, q.y, q.z, q.w,
                             t.scale.x, t.scale.y, t.scale.z};
        w.f32s(v, 10);
      }
    }
    if (!w.ok()) return Fail(ProtoError::kTooLarge);
    size = w.size();
  }
  ByteWriter patch(out.first(4));
  patch.u32(uint32_t(size - kHeaderBytes));
  return size;
}

Result<PoseHeader> decode_pose_header(std::span<const std::byte> body) {
  ByteReader r(body);
  PoseHeader h;
  uint8_t enc, space;
  if (!r.u32(h.avatar_id) || !r.u32(h.sequence) || !r.u64(h.tick) || !r.u16(h.clip) || !r.u8(enc) || !r.u8(space) ||
      !r.f32(h.sample_time) || !r.u16(h.count) || !r.u16(h.flags))
    return Fail(ProtoError::kTruncated);
  if (enc == uint8_t(Encoding::kDelta)) return Fail(ProtoError::kUnsupportedEncoding);
  if (enc < uint8_t(Encoding::kMat43F32) || enc > uint8_t(Encoding::kTrsQ) || space > uint8_t(Space::kPalette))
    return Fail(ProtoError::kUnknownType);
  h.encoding = Encoding(enc);
  h.space = Space(space);
  if (!encoding_allows(h.encoding, h.space)) return Fail(ProtoError::kUnsupportedEncoding);
  if (!pose_flags_valid(h.flags)) return Fail(ProtoError::kBadReserved);
  if (!std::isfinite(h.sample_time)) return Fail(ProtoError::kNonFinite);
  if (h.root_moved()) {
    auto world = read_world_block(r);
    if (!world) return Fail(world.error());
    h.world = *world;
  }
  return h;
}

Result<PoseHeader> decode_pose(const PoseLayout& layout, std::span<const std::byte> body, const PoseOutput& out) {
  auto hr = decode_pose_header(body);
  if (!hr) return hr;
  const PoseHeader h = *hr;
  if (h.count != layout.entry_count(h.space)) return Fail(ProtoError::kBadCount);
  if (layout.clip_count > 0 && h.clip >= layout.clip_count && h.clip != kLiveClip) return Fail(ProtoError::kOutOfRange);
  const bool to_locals = h.encoding != Encoding::kMat43F32;
  if (to_locals ? out.locals.size() < h.count : out.matrices.size() < h.count) return Fail(ProtoError::kBadCount);
  if (layout.rest_translations.size() < layout.node_count) return Fail(ProtoError::kBadCount);
  const std::span<const std::byte> payload = body.subspan(h.payload_offset());
  if (h.encoding == Encoding::kTrsQ) {
    BitReader br(payload);
    // Read in chunks on the stack, then dequantised together (four or eight at a time).
    QuantizedChunk chunk;
    QuantizedNode* nodes = chunk.nodes();
    bool finite = true;  // reported after truncation and trailing bytes, as the order of the checks has it
    for (uint16_t i = 0, m; i < h.count; i += m) {
      m = QuantizedChunk::size_at(uint16_t(h.count - i));
      for (uint16_t k = 0; k < m; ++k)
        if (!read_trs_q_entry(br, layout.quantization, nodes[k])) return Fail(ProtoError::kTruncated);
      finite &= dequantize_nodes(layout.quantization, std::span(nodes, m),
                                 std::span(layout.rest_translations).subspan(i, m), out.locals.subspan(i, m));
    }
    if (br.bytes_consumed() != payload.size()) return Fail(ProtoError::kTrailingBytes);
    if (!finite) return Fail(ProtoError::kNonFinite);
    return h;
  }
  const std::size_t per = h.encoding == Encoding::kMat43F32 ? 12 : 10;
  if (payload.size() < std::size_t(h.count) * per * 4) return Fail(ProtoError::kTruncated);
  if (payload.size() > std::size_t(h.count) * per * 4) return Fail(ProtoError::kTrailingBytes);
  ByteReader r(payload);
  for (uint16_t i = 0; i < h.count; ++i) {
    float v[12];
    r.f32s(v, per);  // the payload's size is checked above
    for (std::size_t k = 0; k < per; ++k)
      if (!std::isfinite(v[k])) return Fail(ProtoError::kNonFinite);
    if (per == 12) {
      out.matrices[i] = anim::from_columns_4x3(v);
    } else {
      const anim::Quat q{v[3], v[4], v[5], v[6]};
      if (std::fabs(anim::length(q) - 1.0f) > 1e-3f) return Fail(ProtoError::kOutOfRange);
      out.locals[i] = {{v[0], v[1], v[2]}, q, {v[7], v[8], v[9]}};
    }
  }
  return h;
}

}  // namespace posecast::proto
