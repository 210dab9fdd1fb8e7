#include "proto/trs_q.h"

#include <algorithm>

#include "anim/simd.h"

namespace posecast::proto {

namespace {

// & rather than &&: one flag, no branch per component.
bool is_one(anim::Vec3 s) { return (s.x == 1.0f) & (s.y == 1.0f) & (s.z == 1.0f); }
bool same(anim::Vec3 a, anim::Vec3 b) { return (a.x == b.x) & (a.y == b.y) & (a.z == b.z); }

}  // namespace

FixedScales::FixedScales(const QuantizationInfo& q) {
  steps = double((1u << q.translation_bits) - 1);
  const float lo_[3] = {q.translation_min.x, q.translation_min.y, q.translation_min.z};
  const float hi_[3] = {q.translation_max.x, q.translation_max.y, q.translation_max.z};
  for (int i = 0; i < 3; ++i) {
    lo[i] = lo_[i];
    scale[i] = fixed_scale(lo_[i], hi_[i], steps);
  }
}

QuantizedNode quantize_node(const QuantizationInfo& q, const FixedScales& f, const anim::Transform& t, anim::Vec3 rest) {
  const bool has_t = !same(t.translation, rest);
  const bool has_s = !is_one(t.scale);
  const SmallestThree s3 = encode_smallest_three(t.rotation, q.rotation_bits);
  QuantizedNode n;
  n.flags = uint8_t(uint32_t(has_t) | uint32_t(has_s) << 1 | s3.largest << 2);
  for (int k = 0; k < 3; ++k) n.rotation[k] = s3.c[k];
  if (has_t) {
    n.translation[0] = encode_fixed_scaled(t.translation.x, f.lo[0], f.scale[0], f.steps);
    n.translation[1] = encode_fixed_scaled(t.translation.y, f.lo[1], f.scale[1], f.steps);
    n.translation[2] = encode_fixed_scaled(t.translation.z, f.lo[2], f.scale[2], f.steps);
  }
  if (has_s) n.scale[0] = float_to_half(t.scale.x), n.scale[1] = float_to_half(t.scale.y), n.scale[2] = float_to_half(t.scale.z);
  return n;
}

void quantize_nodes(const QuantizationInfo& q, const FixedScales& f, std::span<const anim::Transform> locals,
                    std::span<const anim::Vec3> rest, std::span<QuantizedNode> out) {
#if defined(POSECAST_HAVE_SSE)
  namespace sse = anim::simd::sse;
  // encode_smallest_three's constants, computed as it computes them.
  const float steps = float((1u << q.rotation_bits) - 1);
  const float scale = steps / (2 * kSmallestThreeRange);
  const float bias = steps * 0.5f + 0.5f;
  const std::size_t n = out.size();
  // Four nodes at a time; the last n % 4 through identity-padded copies.
  anim::Transform tail[4];
  for (std::size_t i = 0; i < n; i += 4) {
    const std::size_t m = std::min<std::size_t>(4, n - i);
    const anim::Transform* block = &locals[i];
    if (m < 4) {
      std::copy(locals.begin() + std::ptrdiff_t(i), locals.begin() + std::ptrdiff_t(n), tail);
      block = tail;
    }
    sse::SmallestThree4 s3;
    sse::smallest_three4(block, scale, bias, steps, s3);
    alignas(16) uint32_t translation[3][4];
    sse::fixed_point4(block, f.lo, f.scale, f.steps, translation);
    for (std::size_t k = 0; k < m; ++k) {
      const anim::Transform& t = block[k];
      QuantizedNode& node = out[i + k];
      const bool has_t = !same(t.translation, rest[i + k]);
      const bool has_s = !is_one(t.scale);
      node.flags = uint8_t(uint32_t(has_t) | uint32_t(has_s) << 1 | s3.largest[k] << 2);
      const uint32_t t_mask = 0u - uint32_t(has_t);  // fields an entry does not carry are 0
      for (int c = 0; c < 3; ++c) {
        node.rotation[c] = s3.c[c][k];
        node.translation[c] = translation[c][k] & t_mask;
      }
      node.scale[0] = node.scale[1] = node.scale[2] = 0;
      // Scales are 1 on most joints of most rigs, so this branch predicts
      // well, and binary16 rounding branches anyway.
      if (has_s) node.scale[0] = float_to_half(t.scale.x), node.scale[1] = float_to_half(t.scale.y), node.scale[2] = float_to_half(t.scale.z);
    }
  }
#else
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = quantize_node(q, f, locals[i], rest[i]);
#endif
}

void dequantize_nodes(const QuantizationInfo& q, std::span<const QuantizedNode> nodes, std::span<const anim::Vec3> rest,
                      std::span<anim::Transform> out) {
#if defined(POSECAST_HAVE_SSE)
  const std::size_t n = nodes.size();
  for (std::size_t i = 0; i < n; i += 4) {
    // The last n % 4 through zero entries (any rotation decodes) and a scratch block.
    const std::size_t m = std::min<std::size_t>(4, n - i);
    alignas(16) uint32_t largest[4] = {}, c[3][4] = {};
    for (std::size_t k = 0; k < m; ++k) {
      const QuantizedNode& node = nodes[i + k];
      largest[k] = node.largest();
      for (int j = 0; j < 3; ++j) c[j][k] = node.rotation[j];
    }
    anim::Transform scratch[4];
    anim::simd::sse::decode_smallest_three4(largest, c, q.rotation_bits, m == 4 ? &out[i] : scratch);
    for (std::size_t k = 0; k < 4 && m < 4; ++k)
      if (k < m) out[i + k].rotation = scratch[k].rotation;
    for (std::size_t k = i; k < i + m; ++k) {
      const QuantizedNode& node = nodes[k];
      anim::Transform& t = out[k];
      // Presence is constant per joint from frame to frame, so these branches predict well.
      t.translation = rest[k];
      if (node.has_translation())
        t.translation = {decode_fixed(node.translation[0], q.translation_min.x, q.translation_max.x, q.translation_bits),
                         decode_fixed(node.translation[1], q.translation_min.y, q.translation_max.y, q.translation_bits),
                         decode_fixed(node.translation[2], q.translation_min.z, q.translation_max.z, q.translation_bits)};
      t.scale = {1, 1, 1};
      if (node.has_scale())
        t.scale = {half_to_float(node.scale[0]), half_to_float(node.scale[1]), half_to_float(node.scale[2])};
    }
  }
#else
  for (std::size_t i = 0; i < nodes.size(); ++i) out[i] = dequantize_node(q, nodes[i], rest[i]);
#endif
}

anim::Transform dequantize_node(const QuantizationInfo& q, const QuantizedNode& n, anim::Vec3 rest) {
  SmallestThree s3;
  s3.largest = n.largest();
  for (int k = 0; k < 3; ++k) s3.c[k] = n.rotation[k];
  anim::Transform t;
  t.rotation = decode_smallest_three(s3, q.rotation_bits);
  t.translation = rest;
  if (n.has_translation())
    t.translation = {decode_fixed(n.translation[0], q.translation_min.x, q.translation_max.x, q.translation_bits),
                     decode_fixed(n.translation[1], q.translation_min.y, q.translation_max.y, q.translation_bits),
                     decode_fixed(n.translation[2], q.translation_min.z, q.translation_max.z, q.translation_bits)};
  t.scale = {1, 1, 1};
  if (n.has_scale()) t.scale = {half_to_float(n.scale[0]), half_to_float(n.scale[1]), half_to_float(n.scale[2])};
  return t;
}

}  // namespace posecast::proto
