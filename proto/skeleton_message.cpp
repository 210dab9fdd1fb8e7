#include "proto/skeleton_message.h"

#include <cmath>

#include "proto/framing.h"
#include "proto/quantize.h"

namespace posecast::proto {

namespace {

constexpr std::size_t kNodeMinBytes = 2 + 4 + 2 + 1 + 40;
constexpr std::size_t kJointBytes = 2 + 48;
constexpr std::size_t kClipMinBytes = 2 + 1 + 4;

void write_transform(ByteWriter& w, const anim::Transform& t) {
  for (float v : {t.translation.x, t.translation.y, t.translation.z, t.rotation.x, t.rotation.y, t.rotation.z,
                  t.rotation.w, t.scale.x, t.scale.y, t.scale.z})
    w.f32(v);
}

bool read_floats(ByteReader& r, float* out, int n, ProtoError& err) {
  for (int i = 0; i < n; ++i) {
    if (!r.f32(out[i])) return err = ProtoError::kTruncated, false;
    if (!std::isfinite(out[i])) return err = ProtoError::kNonFinite, false;
  }
  return true;
}

// A str8 that is UTF-8 (PROTOCOL.md §1); `err` says which check failed.
bool read_string(ByteReader& r, std::string& s, ProtoError& err) {
  std::string_view v;
  if (!r.str8(v)) return err = ProtoError::kTruncated, false;
  if (!is_utf8(v)) return err = ProtoError::kBadString, false;
  s.assign(v);
  return true;
}

}  // namespace

std::size_t measure(const SkeletonMessage& m) {
  std::size_t n = kHeaderBytes + 4 + 3 + m.avatar_name.size() + m.source.size() + m.skin_name.size();
  n += 2;
  for (const auto& node : m.nodes) n += kNodeMinBytes + node.name.size();
  n += 2 + m.joints.size() * kJointBytes;
  n += 2;
  for (const auto& c : m.clips) n += kClipMinBytes + c.name.size();
  n += 2 + 24;
  return n;
}

Result<std::size_t> encode(const SkeletonMessage& m, std::span<std::byte> out) {
  if (m.nodes.size() > kMaxWireNodes || m.joints.size() > m.nodes.size() || m.clips.size() > kMaxClips)
    return Fail(ProtoError::kBadCount);
  for (const std::string* s : {&m.avatar_name, &m.source, &m.skin_name})
    if (!is_str8(*s)) return Fail(ProtoError::kBadString);
  for (const auto& node : m.nodes)
    if (!is_str8(node.name)) return Fail(ProtoError::kBadString);
  for (const auto& c : m.clips)
    if (!is_str8(c.name)) return Fail(ProtoError::kBadString);
  const std::size_t size = measure(m);
  if (size - kHeaderBytes > kMaxBodyBytes) return Fail(ProtoError::kTooLarge);
  if (out.size() < size) return Fail(ProtoError::kTooLarge);
  ByteWriter w(out);
  write_header(w, MessageType::kSkeleton, uint32_t(size - kHeaderBytes));
  w.u32(m.avatar_id);
  w.str8(m.avatar_name);
  w.str8(m.source);
  w.str8(m.skin_name);
  w.u16(uint16_t(m.nodes.size()));
  for (const auto& node : m.nodes) {
    w.i16(node.parent);
    w.i32(node.gltf_node);
    w.i16(node.joint);
    w.str8(node.name);
    write_transform(w, node.rest);
  }
  w.u16(uint16_t(m.joints.size()));
  for (const auto& j : m.joints) {
    w.u16(j.node);
    float c[12];
    anim::to_columns_4x3(j.inverse_bind, c);
    for (float v : c) w.f32(v);
  }
  w.u16(uint16_t(m.clips.size()));
  for (const auto& c : m.clips) {
    w.u16(c.index);
    w.str8(c.name);
    w.f32(c.duration);
  }
  const QuantizationInfo& q = m.quantization;
  w.u8(q.rotation_bits);
  w.u8(q.translation_bits);
  for (float v : {q.translation_min.x, q.translation_min.y, q.translation_min.z, q.translation_max.x,
                  q.translation_max.y, q.translation_max.z})
    w.f32(v);
  return w.size();
}

Result<void> decode(std::span<const std::byte> body, SkeletonMessage& m) {
  ByteReader r(body);
  ProtoError err = ProtoError::kTruncated;
  if (!r.u32(m.avatar_id)) return Fail(ProtoError::kTruncated);
  if (!read_string(r, m.avatar_name, err) || !read_string(r, m.source, err) || !read_string(r, m.skin_name, err))
    return Fail(err);
  uint16_t node_count;
  if (!r.u16(node_count)) return Fail(ProtoError::kTruncated);
  if (node_count == 0 || node_count > kMaxWireNodes) return Fail(ProtoError::kBadCount);
  if (std::size_t(node_count) * kNodeMinBytes > r.remaining()) return Fail(ProtoError::kTruncated);
  m.nodes.assign(node_count, {});
  for (std::size_t i = 0; i < node_count; ++i) {
    SkeletonNode& n = m.nodes[i];
    if (!r.i16(n.parent) || !r.i32(n.gltf_node) || !r.i16(n.joint)) return Fail(ProtoError::kTruncated);
    if (!read_string(r, n.name, err)) return Fail(err);
    if (n.parent < -1 || n.parent >= int(i) || n.gltf_node < 0 || n.joint < -1) return Fail(ProtoError::kOutOfRange);
    float t[10];
    if (!read_floats(r, t, 10, err)) return Fail(err);
    n.rest = {{t[0], t[1], t[2]}, {t[3], t[4], t[5], t[6]}, {t[7], t[8], t[9]}};
    if (std::fabs(anim::length(n.rest.rotation) - 1.0f) > 1e-3f) return Fail(ProtoError::kOutOfRange);
  }
  uint16_t joint_count;
  if (!r.u16(joint_count)) return Fail(ProtoError::kTruncated);
  if (joint_count == 0 || joint_count > node_count) return Fail(ProtoError::kBadCount);
  if (std::size_t(joint_count) * kJointBytes > r.remaining()) return Fail(ProtoError::kTruncated);
  m.joints.assign(joint_count, {});
  for (std::size_t j = 0; j < joint_count; ++j) {
    if (!r.u16(m.joints[j].node)) return Fail(ProtoError::kTruncated);
    if (m.joints[j].node >= node_count || m.nodes[m.joints[j].node].joint != int(j)) return Fail(ProtoError::kOutOfRange);
    float c[12];
    if (!read_floats(r, c, 12, err)) return Fail(err);
    m.joints[j].inverse_bind = anim::from_columns_4x3(c);
  }
  for (const auto& n : m.nodes)
    if (n.joint >= int(joint_count)) return Fail(ProtoError::kOutOfRange);
  uint16_t clip_count;
  if (!r.u16(clip_count)) return Fail(ProtoError::kTruncated);
  if (clip_count > kMaxClips) return Fail(ProtoError::kBadCount);
  if (std::size_t(clip_count) * kClipMinBytes > r.remaining()) return Fail(ProtoError::kTruncated);
  m.clips.assign(clip_count, {});
  for (auto& c : m.clips) {
    if (!r.u16(c.index)) return Fail(ProtoError::kTruncated);
    if (!read_string(r, c.name, err)) return Fail(err);
    if (!r.f32(c.duration)) return Fail(ProtoError::kTruncated);
    if (!std::isfinite(c.duration)) return Fail(ProtoError::kNonFinite);
    if (c.duration < 0) return Fail(ProtoError::kOutOfRange);
  }
  QuantizationInfo& q = m.quantization;
  float b[6];
  if (!r.u8(q.rotation_bits) || !r.u8(q.translation_bits)) return Fail(ProtoError::kTruncated);
  if (!read_floats(r, b, 6, err)) return Fail(err);
  q.translation_min = {b[0], b[1], b[2]};
  q.translation_max = {b[3], b[4], b[5]};
  if (q.rotation_bits < kMinRotationBits || q.rotation_bits > kMaxRotationBits ||
      q.translation_bits < kMinTranslationBits || q.translation_bits > kMaxTranslationBits)
    return Fail(ProtoError::kOutOfRange);
  if (b[0] > b[3] || b[1] > b[4] || b[2] > b[5]) return Fail(ProtoError::kOutOfRange);
  if (r.remaining()) return Fail(ProtoError::kTrailingBytes);
  return {};
}

}  // namespace posecast::proto
