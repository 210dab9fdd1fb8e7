#include "proto/trs_q.h"

#include <algorithm>
#include <cstddef>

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

#if defined(POSECAST_HAVE_SSE)
// quantize_nodes stores each node with two vector stores, dequantize_nodes
// loads it with two vector loads: (flags, c0, c1, c2) and (t0, t1, t2, s0 | s1 << 16).
static_assert(offsetof(QuantizedNode, rotation) == 4 && offsetof(QuantizedNode, translation) == 16 &&
              offsetof(QuantizedNode, scale) == 28 && sizeof(QuantizedNode) >= 32);
#endif

void quantize_nodes(const QuantizationInfo& q, const FixedScales& f, std::span<const anim::Transform> locals,
                    std::span<const anim::Vec3> rest, std::span<QuantizedNode> out) {
#if defined(POSECAST_HAVE_SSE)
  namespace sse = anim::simd::sse;
  // encode_smallest_three's constants, computed as it computes them.
  const float steps = float((1u << q.rotation_bits) - 1);
  const float scale = steps / (2 * kSmallestThreeRange);
  const float bias = steps * 0.5f + 0.5f;
  const __m128 one = _mm_set1_ps(1.0f);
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
    const sse::SmallestThree4 s3 = sse::smallest_three4(block, scale, bias, steps);
    // Translations (x, y, z, qx) and scales (qw, x, y, z) of the four, transposed.
    const float* p = &block->translation.x;
    __m128 t[4] = {_mm_loadu_ps(p), _mm_loadu_ps(p + 10), _mm_loadu_ps(p + 20), _mm_loadu_ps(p + 30)};
    __m128 sc[4] = {_mm_loadu_ps(p + 6), _mm_loadu_ps(p + 16), _mm_loadu_ps(p + 26), _mm_loadu_ps(p + 36)};
    _MM_TRANSPOSE4_PS(t[0], t[1], t[2], t[3]);
    _MM_TRANSPOSE4_PS(sc[0], sc[1], sc[2], sc[3]);
    // Lanes past the last node compare with its rest value: their results are not stored.
    auto r = [&](std::size_t k) { return rest[i + std::min(k, m - 1)]; };
    const anim::Vec3 r0 = r(0), r1 = r(1), r2 = r(2), r3 = r(3);
    // quantize_node's !same(translation, rest) and !is_one(scale); NaN compares unequal in both.
    const __m128 has_t = _mm_or_ps(_mm_or_ps(_mm_cmpneq_ps(t[0], _mm_setr_ps(r0.x, r1.x, r2.x, r3.x)),
                                             _mm_cmpneq_ps(t[1], _mm_setr_ps(r0.y, r1.y, r2.y, r3.y))),
                                   _mm_cmpneq_ps(t[2], _mm_setr_ps(r0.z, r1.z, r2.z, r3.z)));
    const __m128 has_s = _mm_or_ps(_mm_or_ps(_mm_cmpneq_ps(sc[1], one), _mm_cmpneq_ps(sc[2], one)), _mm_cmpneq_ps(sc[3], one));
    __m128i translation[3];
    sse::fixed_point4(t, f.lo, f.scale, f.steps, translation);
    const __m128i flags = _mm_or_si128(
        _mm_or_si128(_mm_and_si128(_mm_castps_si128(has_t), _mm_set1_epi32(1)), _mm_and_si128(_mm_castps_si128(has_s), _mm_set1_epi32(2))),
        _mm_slli_epi32(s3.largest, 2));
    // Fields an entry does not carry are 0; scales are set below, where carried.
    __m128 head[4] = {_mm_castsi128_ps(flags), _mm_castsi128_ps(s3.c[0]), _mm_castsi128_ps(s3.c[1]), _mm_castsi128_ps(s3.c[2])};
    __m128 body[4] = {_mm_and_ps(_mm_castsi128_ps(translation[0]), has_t), _mm_and_ps(_mm_castsi128_ps(translation[1]), has_t),
                      _mm_and_ps(_mm_castsi128_ps(translation[2]), has_t), _mm_setzero_ps()};
    _MM_TRANSPOSE4_PS(head[0], head[1], head[2], head[3]);
    _MM_TRANSPOSE4_PS(body[0], body[1], body[2], body[3]);
    const int scaled = _mm_movemask_ps(has_s);
    for (std::size_t k = 0; k < m; ++k) {
      QuantizedNode& node = out[i + k];
      auto* to = reinterpret_cast<float*>(&node);
      _mm_storeu_ps(to, head[k]);
      _mm_storeu_ps(to + 4, body[k]);
      node.scale[2] = 0;
      // Scales are 1 on most joints of most rigs, so this branch predicts
      // well, and binary16 rounding branches anyway.
      if (scaled >> k & 1) {
        const anim::Vec3 v = block[k].scale;
        node.scale[0] = float_to_half(v.x), node.scale[1] = float_to_half(v.y), node.scale[2] = float_to_half(v.z);
      }
    }
  }
#else
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = quantize_node(q, f, locals[i], rest[i]);
#endif
}

void dequantize_nodes(const QuantizationInfo& q, std::span<const QuantizedNode> nodes, std::span<const anim::Vec3> rest,
                      std::span<anim::Transform> out) {
#if defined(POSECAST_HAVE_SSE)
  namespace sse = anim::simd::sse;
  // decode_fixed's per-frame constants; an axis whose range is empty (hi <= lo, or NaN) decodes every value to lo.
  const float lo[3] = {q.translation_min.x, q.translation_min.y, q.translation_min.z};
  const float hi[3] = {q.translation_max.x, q.translation_max.y, q.translation_max.z};
  const uint32_t top = (1u << q.translation_bits) - 1;
  const __m128i top_i = _mm_set1_epi32(int(top));
  const __m128d top_d = _mm_set1_pd(double(top));
  const __m128 one = _mm_set1_ps(1.0f);
  const std::size_t n = nodes.size();
  for (std::size_t i = 0; i < n; i += 4) {
    const std::size_t m = std::min<std::size_t>(4, n - i);
    // Lane k is node i + k; the last n % 4 lanes are zero entries (any rotation decodes).
    // Whole-node loads, not lane stores then a vector load (that stalls on store forwarding).
    __m128 head[4], tail[4];  // (flags, c0, c1, c2) and (t0, t1, t2, s0 | s1 << 16)
    alignas(16) uint32_t s2[4] = {};
    for (std::size_t k = 0; k < 4; ++k) {
      head[k] = tail[k] = _mm_setzero_ps();
      if (k >= m) continue;
      const auto* p = reinterpret_cast<const float*>(&nodes[i + k]);
      head[k] = _mm_loadu_ps(p);
      tail[k] = _mm_loadu_ps(p + 4);
      s2[k] = nodes[i + k].scale[2];
    }
    _MM_TRANSPOSE4_PS(head[0], head[1], head[2], head[3]);
    _MM_TRANSPOSE4_PS(tail[0], tail[1], tail[2], tail[3]);
    const __m128i flags = _mm_and_si128(_mm_castps_si128(head[0]), _mm_set1_epi32(0xFF));
    const __m128i c[3] = {_mm_castps_si128(head[1]), _mm_castps_si128(head[2]), _mm_castps_si128(head[3])};
    __m128 rotation[4];
    sse::decode_smallest_three4(_mm_and_si128(_mm_srli_epi32(flags, 2), _mm_set1_epi32(3)), c, q.rotation_bits, rotation);

    __m128 t[4];
    for (int a = 0; a < 3; ++a)
      t[a] = hi[a] > lo[a] ? sse::decode_fixed4(_mm_castps_si128(tail[a]), top_i, top_d, _mm_set1_pd(double(lo[a])),
                                                _mm_set1_pd(double(hi[a]) - double(lo[a])))
                           : _mm_set1_ps(lo[a]);
    t[3] = _mm_setzero_ps();
    const __m128i halves01 = _mm_castps_si128(tail[3]);
    __m128 s[4] = {sse::half_to_float4(_mm_and_si128(halves01, _mm_set1_epi32(0xFFFF))),
                   sse::half_to_float4(_mm_srli_epi32(halves01, 16)),
                   sse::half_to_float4(_mm_load_si128(reinterpret_cast<const __m128i*>(s2))), _mm_setzero_ps()};
    _MM_TRANSPOSE4_PS(t[0], t[1], t[2], t[3]);
    _MM_TRANSPOSE4_PS(s[0], s[1], s[2], s[3]);

    alignas(16) uint32_t f[4];
    _mm_store_si128(reinterpret_cast<__m128i*>(f), flags);
    auto store3 = [](float* to, __m128 v) {  // x, y, z only: the next field (or transform) is not this one's
      _mm_storel_pi(reinterpret_cast<__m64*>(to), v);
      _mm_store_ss(to + 2, _mm_movehl_ps(v, v));
    };
    for (std::size_t k = 0; k < m; ++k) {
      anim::Transform& to = out[i + k];
      const anim::Vec3 r = rest[i + k];
      store3(&to.translation.x, f[k] & 1u ? t[k] : _mm_setr_ps(r.x, r.y, r.z, 0));
      _mm_storeu_ps(&to.rotation.x, rotation[k]);
      store3(&to.scale.x, f[k] & 2u ? s[k] : one);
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
