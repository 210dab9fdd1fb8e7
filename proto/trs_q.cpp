#include "proto/trs_q.h"

#include <algorithm>
#include <cstddef>

#include "anim/simd.h"
#include "anim/simd_path.h"
#if defined(POSECAST_HAVE_SSE)
#include "anim/simd_avx2.h"
#endif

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
namespace {

namespace sse = anim::simd::sse;
namespace avx2 = anim::simd::avx2;

// A node is stored as two vector rows, (flags, c0, c1, c2) and (t0, t1, t2,
// s0 | s1 << 16), and scale[2] apart; read as those two rows and a third,
// bytes 20-35, whose last word holds scale[2] (and two padding bytes).
static_assert(offsetof(QuantizedNode, rotation) == 4 && offsetof(QuantizedNode, translation) == 16 &&
              offsetof(QuantizedNode, scale) == 28 && sizeof(QuantizedNode) == 36);

// encode_smallest_three's constants, computed as it computes them.
struct RotationScales {
  float steps, scale, bias;
  explicit RotationScales(unsigned bits)
      : steps(float((1u << bits) - 1)), scale(steps / (2 * kSmallestThreeRange)), bias(steps * 0.5f + 0.5f) {}
};

// head: (flags, c0, c1, c2); body: the translation (0 when not carried) and
// scale[0] | scale[1] << 16.
[[gnu::always_inline]] inline void store_node(QuantizedNode& node, __m128 head, __m128 body, uint16_t scale_z) {
  auto* to = reinterpret_cast<float*>(&node);
  _mm_storeu_ps(to, head);
  _mm_storeu_ps(to + 4, body);
  node.scale[2] = scale_z;
}

// The kernels take pointers and a count, six arguments in registers: a third
// span would go on the stack, and its 16-byte reload of two 8-byte stores
// stalls on store forwarding (measured: a tenth of a demo frame's encode).

// kernel(in, rest, out) on n < W nodes through copies padded to W: value-
// initialised entries (identity transforms, zero nodes) at a zero rest, whose
// results are dropped.
template <std::size_t W, typename In, typename Out, typename Kernel>
void run_padded(const In* in, const anim::Vec3* rest, Out* out, std::size_t n, Kernel kernel) {
  In padded_in[W] = {};
  anim::Vec3 padded_rest[W] = {};
  Out padded_out[W];
  std::copy_n(in, n, padded_in);
  std::copy_n(rest, n, padded_rest);
  kernel(padded_in, padded_rest, padded_out);
  std::copy_n(padded_out, n, out);
}

// Four nodes at a time. The last n % 4 nodes are the block of the last four,
// whose first nodes are quantized again to the same bits (the same code on
// the same floats; no lane reads another). Fewer than four nodes go through
// padded copies.
void quantize_sse(const QuantizationInfo& q, const FixedScales& f, const anim::Transform* locals, const anim::Vec3* rest,
                  QuantizedNode* out, std::size_t n) {
  if (n < 4)
    return run_padded<4>(locals, rest, out, n, [&](auto* in, auto* r, auto* o) { quantize_sse(q, f, in, r, o, 4); });
  const RotationScales rs(q.rotation_bits);
  const __m128 one = _mm_set1_ps(1.0f);
  for (std::size_t next = 0; next < n; next += 4) {
    const std::size_t i = std::min(next, n - 4);
    const anim::Transform* block = &locals[i];
    const sse::SmallestThree4 s3 = sse::smallest_three4(block, rs.scale, rs.bias, rs.steps);
    // Translations (x, y, z, qx) and scales (qw, x, y, z) of the four, transposed.
    const float* p = &block->translation.x;
    __m128 t[4] = {_mm_loadu_ps(p), _mm_loadu_ps(p + 10), _mm_loadu_ps(p + 20), _mm_loadu_ps(p + 30)};
    __m128 sc[4] = {_mm_loadu_ps(p + 6), _mm_loadu_ps(p + 16), _mm_loadu_ps(p + 26), _mm_loadu_ps(p + 36)};
    _MM_TRANSPOSE4_PS(t[0], t[1], t[2], t[3]);
    _MM_TRANSPOSE4_PS(sc[0], sc[1], sc[2], sc[3]);
    const anim::Vec3* r = &rest[i];
    // quantize_node's !same(translation, rest) and !is_one(scale); NaN compares unequal in both.
    const __m128 has_t = _mm_or_ps(_mm_or_ps(_mm_cmpneq_ps(t[0], _mm_setr_ps(r[0].x, r[1].x, r[2].x, r[3].x)),
                                             _mm_cmpneq_ps(t[1], _mm_setr_ps(r[0].y, r[1].y, r[2].y, r[3].y))),
                                   _mm_cmpneq_ps(t[2], _mm_setr_ps(r[0].z, r[1].z, r[2].z, r[3].z)));
    const __m128 has_s = _mm_or_ps(_mm_or_ps(_mm_cmpneq_ps(sc[1], one), _mm_cmpneq_ps(sc[2], one)), _mm_cmpneq_ps(sc[3], one));
    __m128i translation[3];
    sse::fixed_point4(t, f.lo, f.scale, f.steps, translation);
    const __m128i flags = _mm_or_si128(_mm_or_si128(_mm_and_si128(_mm_castps_si128(has_t), _mm_set1_epi32(1)),
                                                    _mm_and_si128(_mm_castps_si128(has_s), _mm_set1_epi32(2))),
                                       _mm_slli_epi32(s3.largest, 2));
    __m128 head[4] = {_mm_castsi128_ps(flags), _mm_castsi128_ps(s3.c[0]), _mm_castsi128_ps(s3.c[1]), _mm_castsi128_ps(s3.c[2])};
    __m128 body[4] = {_mm_and_ps(_mm_castsi128_ps(translation[0]), has_t), _mm_and_ps(_mm_castsi128_ps(translation[1]), has_t),
                      _mm_and_ps(_mm_castsi128_ps(translation[2]), has_t), _mm_setzero_ps()};
    _MM_TRANSPOSE4_PS(head[0], head[1], head[2], head[3]);
    _MM_TRANSPOSE4_PS(body[0], body[1], body[2], body[3]);
    const int scaled = _mm_movemask_ps(has_s);
    for (std::size_t k = 0; k < 4; ++k) {
      QuantizedNode& node = out[i + k];
      store_node(node, head[k], body[k], 0);
      // Scales are 1 on most joints of most rigs, so this branch predicts
      // well, and float_to_half branches anyway (AVX2 has F16C instead).
      if (scaled >> k & 1) {
        const anim::Vec3 s = block[k].scale;
        node.scale[0] = float_to_half(s.x), node.scale[1] = float_to_half(s.y), node.scale[2] = float_to_half(s.z);
      }
    }
  }
}

// quantize_sse's steps eight nodes at a time (lane j: node j).
POSECAST_AVX2_EXACT void quantize_avx2(const QuantizationInfo& q, const FixedScales& f, const anim::Transform* locals,
                                       const anim::Vec3* rest, QuantizedNode* out, std::size_t n) {
  static_assert(QuantizedChunk::kWidestBlock == 8);
  if (n < 8)
    return run_padded<8>(locals, rest, out, n, [&](auto* in, auto* r, auto* o) { quantize_avx2(q, f, in, r, o, 8); });
  const RotationScales rs(q.rotation_bits);
  const __m256 one = _mm256_set1_ps(1.0f);
  for (std::size_t next = 0; next < n; next += 8) {
    const std::size_t i = std::min(next, n - 8);  // as quantize_sse's last block
    const anim::Transform* block = &locals[i];
    const avx2::SmallestThree8 s3 = avx2::smallest_three8(block, rs.scale, rs.bias, rs.steps);
    const float* p = &block->translation.x;
    auto lanes = [p](int k, int offset) POSECAST_AVX2 { return avx2::load_lanes(p + 10 * k + offset, p + 10 * (k + 4) + offset); };
    __m256 t[4] = {lanes(0, 0), lanes(1, 0), lanes(2, 0), lanes(3, 0)};
    __m256 sc[4] = {lanes(0, 6), lanes(1, 6), lanes(2, 6), lanes(3, 6)};
    avx2::transpose_lanes(t[0], t[1], t[2], t[3]);
    avx2::transpose_lanes(sc[0], sc[1], sc[2], sc[3]);
    static_assert(sizeof(anim::Vec3) == 3 * sizeof(float));
    __m256 rest_x, rest_y, rest_z;
    avx2::deinterleave3(&rest[i].x, rest_x, rest_y, rest_z);
    const __m256 has_t = _mm256_or_ps(
        _mm256_or_ps(_mm256_cmp_ps(t[0], rest_x, _CMP_NEQ_UQ), _mm256_cmp_ps(t[1], rest_y, _CMP_NEQ_UQ)),
        _mm256_cmp_ps(t[2], rest_z, _CMP_NEQ_UQ));
    const __m256 has_s = _mm256_or_ps(_mm256_or_ps(_mm256_cmp_ps(sc[1], one, _CMP_NEQ_UQ), _mm256_cmp_ps(sc[2], one, _CMP_NEQ_UQ)),
                                      _mm256_cmp_ps(sc[3], one, _CMP_NEQ_UQ));
    __m256i translation[3];
    avx2::fixed_point8(t, f.lo, f.scale, f.steps, translation);
    const __m256i flags =
        _mm256_or_si256(_mm256_or_si256(_mm256_and_si256(_mm256_castps_si256(has_t), _mm256_set1_epi32(1)),
                                        _mm256_and_si256(_mm256_castps_si256(has_s), _mm256_set1_epi32(2))),
                        _mm256_slli_epi32(s3.largest, 2));
    __m256 head[4] = {_mm256_castsi256_ps(flags), _mm256_castsi256_ps(s3.c[0]), _mm256_castsi256_ps(s3.c[1]),
                      _mm256_castsi256_ps(s3.c[2])};
    // The scales in binary16, 0 where not carried; no branch per node.
    __m256i halves[3];
    for (int a = 0; a < 3; ++a) halves[a] = _mm256_and_si256(avx2::float_to_half8(sc[a + 1]), _mm256_castps_si256(has_s));
    __m256 body[4] = {_mm256_and_ps(_mm256_castsi256_ps(translation[0]), has_t),
                      _mm256_and_ps(_mm256_castsi256_ps(translation[1]), has_t),
                      _mm256_and_ps(_mm256_castsi256_ps(translation[2]), has_t),
                      _mm256_castsi256_ps(_mm256_or_si256(halves[0], _mm256_slli_epi32(halves[1], 16)))};
    avx2::transpose_lanes(head[0], head[1], head[2], head[3]);  // head[k]: node k low, node k + 4 high
    avx2::transpose_lanes(body[0], body[1], body[2], body[3]);
    alignas(32) uint32_t scale_z[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(scale_z), halves[2]);
    for (std::size_t k = 0; k < 8; ++k) {
      const __m256 h = head[k % 4], b = body[k % 4];
      store_node(out[i + k], k < 4 ? _mm256_castps256_ps128(h) : _mm256_extractf128_ps(h, 1),
                 k < 4 ? _mm256_castps256_ps128(b) : _mm256_extractf128_ps(b, 1), uint16_t(scale_z[k]));
    }
  }
}

// decode_fixed's per-frame constants; an axis whose range is empty (hi <= lo,
// or NaN) decodes every value to lo.
struct FixedDecode {
  float lo[3];
  double range[3];
  bool empty[3];
  uint32_t top;
  explicit FixedDecode(const QuantizationInfo& q) : top((1u << q.translation_bits) - 1) {
    const float lo_[3] = {q.translation_min.x, q.translation_min.y, q.translation_min.z};
    const float hi_[3] = {q.translation_max.x, q.translation_max.y, q.translation_max.z};
    for (int a = 0; a < 3; ++a) lo[a] = lo_[a], range[a] = double(hi_[a]) - double(lo_[a]), empty[a] = !(hi_[a] > lo_[a]);
  }
};

// One transform from its rows (x, y, z, _): translation and scale only where
// the entry carries them.
[[gnu::always_inline]] inline void store_transform(anim::Transform& to, uint32_t flags, __m128 translation,
                                                   __m128 rotation, __m128 scale, anim::Vec3 rest) {
  sse::store3(&to.translation.x, flags & 1u ? translation : sse::load3(&rest.x));
  _mm_storeu_ps(&to.rotation.x, rotation);
  sse::store3(&to.scale.x, flags & 2u ? scale : _mm_set1_ps(1.0f));
}

// A lane of every half that is a binary16 infinity or NaN (exponent all
// ones), in lanes whose entry carries a scale (flags bit 1).
[[gnu::always_inline]] inline __m128i nonfinite_scales4(__m128i flags, const __m128i halves[3]) {
  const __m128i exponent = _mm_set1_epi32(0x7C00);
  auto all_ones = [&](__m128i h) { return _mm_cmpeq_epi32(_mm_and_si128(h, exponent), exponent); };
  const __m128i scaled = _mm_cmpeq_epi32(_mm_and_si128(flags, _mm_set1_epi32(2)), _mm_set1_epi32(2));
  return _mm_and_si128(scaled, _mm_or_si128(_mm_or_si128(all_ones(halves[0]), all_ones(halves[1])), all_ones(halves[2])));
}

// Four nodes at a time, the last n % 4 as the block of the last four (as
// quantize_sse); fewer than four through padded copies. Each node is three
// whole-row loads (bytes 0-15, 16-31 and 20-35, whose last word holds
// scale[2]), not lane stores then a vector load (that stalls on store
// forwarding). False when a carried scale is non-finite, as finite_scales.
bool dequantize_sse(const QuantizationInfo& q, const QuantizedNode* nodes, const anim::Vec3* rest, anim::Transform* out,
                    std::size_t n) {
  if (n < 4) {
    bool finite = true;
    run_padded<4>(nodes, rest, out, n, [&](auto* in, auto* r, auto* o) { finite = dequantize_sse(q, in, r, o, 4); });
    return finite;
  }
  const FixedDecode fd(q);
  const __m128i top_i = _mm_set1_epi32(int(fd.top));
  const __m128d top_d = _mm_set1_pd(double(fd.top));
  __m128i nonfinite = _mm_setzero_si128();
  for (std::size_t next = 0; next < n; next += 4) {
    const std::size_t i = std::min(next, n - 4);
    __m128 head[4], tail[4], end[4];  // (flags, c0, c1, c2), (t0, t1, t2, s0 | s1 << 16) and (t1, t2, s0 | s1 << 16, s2)
    for (std::size_t k = 0; k < 4; ++k) {
      const auto* p = reinterpret_cast<const float*>(&nodes[i + k]);
      head[k] = _mm_loadu_ps(p);
      tail[k] = _mm_loadu_ps(p + 4);
      end[k] = _mm_loadu_ps(p + 5);
    }
    _MM_TRANSPOSE4_PS(head[0], head[1], head[2], head[3]);
    _MM_TRANSPOSE4_PS(tail[0], tail[1], tail[2], tail[3]);
    _MM_TRANSPOSE4_PS(end[0], end[1], end[2], end[3]);
    const __m128i flags = _mm_and_si128(_mm_castps_si128(head[0]), _mm_set1_epi32(0xFF));
    const __m128i c[3] = {_mm_castps_si128(head[1]), _mm_castps_si128(head[2]), _mm_castps_si128(head[3])};
    __m128 rotation[4];
    sse::decode_smallest_three4(_mm_and_si128(_mm_srli_epi32(flags, 2), _mm_set1_epi32(3)), c, q.rotation_bits, rotation);
    __m128 t[4];
    for (int a = 0; a < 3; ++a)
      t[a] = fd.empty[a] ? _mm_set1_ps(fd.lo[a])
                         : sse::decode_fixed4(_mm_castps_si128(tail[a]), top_i, top_d, _mm_set1_pd(double(fd.lo[a])),
                                              _mm_set1_pd(fd.range[a]));
    t[3] = _mm_setzero_ps();
    const __m128i halves01 = _mm_castps_si128(tail[3]), low16 = _mm_set1_epi32(0xFFFF);
    const __m128i halves[3] = {_mm_and_si128(halves01, low16), _mm_srli_epi32(halves01, 16),
                               _mm_and_si128(_mm_castps_si128(end[3]), low16)};
    nonfinite = _mm_or_si128(nonfinite, nonfinite_scales4(flags, halves));
    __m128 s[4] = {sse::half_to_float4(halves[0]), sse::half_to_float4(halves[1]), sse::half_to_float4(halves[2]),
                   _mm_setzero_ps()};
    _MM_TRANSPOSE4_PS(t[0], t[1], t[2], t[3]);
    _MM_TRANSPOSE4_PS(s[0], s[1], s[2], s[3]);
    alignas(16) uint32_t f[4];
    _mm_store_si128(reinterpret_cast<__m128i*>(f), flags);
    for (std::size_t k = 0; k < 4; ++k) store_transform(out[i + k], f[k], t[k], rotation[k], s[k], rest[i + k]);
  }
  return _mm_movemask_epi8(nonfinite) == 0;
}

// nonfinite_scales4 on eight lanes.
POSECAST_AVX2_INLINE __m256i nonfinite_scales8(__m256i flags, const __m256i halves[3]) {
  const __m256i exponent = _mm256_set1_epi32(0x7C00);
  auto all_ones = [&](__m256i h) POSECAST_AVX2 { return _mm256_cmpeq_epi32(_mm256_and_si256(h, exponent), exponent); };
  const __m256i scaled = _mm256_cmpeq_epi32(_mm256_and_si256(flags, _mm256_set1_epi32(2)), _mm256_set1_epi32(2));
  return _mm256_and_si256(scaled,
                          _mm256_or_si256(_mm256_or_si256(all_ones(halves[0]), all_ones(halves[1])), all_ones(halves[2])));
}

// dequantize_sse's steps eight nodes at a time (lane j: node j).
POSECAST_AVX2_EXACT bool dequantize_avx2(const QuantizationInfo& q, const QuantizedNode* nodes, const anim::Vec3* rest,
                                         anim::Transform* out, std::size_t n) {
  if (n < 8) {
    bool finite = true;
    run_padded<8>(nodes, rest, out, n, [&](auto* in, auto* r, auto* o) { finite = dequantize_avx2(q, in, r, o, 8); });
    return finite;
  }
  const FixedDecode fd(q);
  const __m256i top_i = _mm256_set1_epi32(int(fd.top));
  const __m256d top_d = _mm256_set1_pd(double(fd.top));
  __m256i nonfinite = _mm256_setzero_si256();
  for (std::size_t next = 0; next < n; next += 8) {
    const std::size_t i = std::min(next, n - 8);
    auto rows = [&](std::size_t k, int offset) POSECAST_AVX2 {
      const auto* p = reinterpret_cast<const float*>(&nodes[i]) + offset;
      return avx2::load_lanes(p + k * sizeof(QuantizedNode) / 4, p + (k + 4) * sizeof(QuantizedNode) / 4);
    };
    static_assert(sizeof(QuantizedNode) % 4 == 0);
    __m256 head[4], tail[4], end[4];
    for (std::size_t k = 0; k < 4; ++k) head[k] = rows(k, 0), tail[k] = rows(k, 4), end[k] = rows(k, 5);
    avx2::transpose_lanes(head[0], head[1], head[2], head[3]);
    avx2::transpose_lanes(tail[0], tail[1], tail[2], tail[3]);
    avx2::transpose_lanes(end[0], end[1], end[2], end[3]);
    const __m256i flags = _mm256_and_si256(_mm256_castps_si256(head[0]), _mm256_set1_epi32(0xFF));
    const __m256i c[3] = {_mm256_castps_si256(head[1]), _mm256_castps_si256(head[2]), _mm256_castps_si256(head[3])};
    __m256 rotation[4];
    avx2::decode_smallest_three8(_mm256_and_si256(_mm256_srli_epi32(flags, 2), _mm256_set1_epi32(3)), c, q.rotation_bits,
                                 rotation);
    __m256 t[4];
    for (int a = 0; a < 3; ++a)
      t[a] = fd.empty[a] ? _mm256_set1_ps(fd.lo[a])
                         : avx2::decode_fixed8(_mm256_castps_si256(tail[a]), top_i, top_d,
                                               _mm256_set1_pd(double(fd.lo[a])), _mm256_set1_pd(fd.range[a]));
    t[3] = _mm256_setzero_ps();
    const __m256i halves01 = _mm256_castps_si256(tail[3]), low16 = _mm256_set1_epi32(0xFFFF);
    const __m256i halves[3] = {_mm256_and_si256(halves01, low16), _mm256_srli_epi32(halves01, 16),
                               _mm256_and_si256(_mm256_castps_si256(end[3]), low16)};
    nonfinite = _mm256_or_si256(nonfinite, nonfinite_scales8(flags, halves));
    __m256 s[4] = {avx2::half_to_float8(halves[0]), avx2::half_to_float8(halves[1]), avx2::half_to_float8(halves[2]),
                   _mm256_setzero_ps()};
    avx2::transpose_lanes(t[0], t[1], t[2], t[3]);
    avx2::transpose_lanes(s[0], s[1], s[2], s[3]);
    alignas(32) uint32_t f[8];
    _mm256_store_si256(reinterpret_cast<__m256i*>(f), flags);
    auto lane = [](__m256 v, std::size_t k) POSECAST_AVX2 {
      return k < 4 ? _mm256_castps256_ps128(v) : _mm256_extractf128_ps(v, 1);
    };
    for (std::size_t k = 0; k < 8; ++k)
      store_transform(out[i + k], f[k], lane(t[k % 4], k), lane(rotation[k % 4], k), lane(s[k % 4], k), rest[i + k]);
  }
  return _mm256_testz_si256(nonfinite, nonfinite);
}

}  // namespace
#endif

void quantize_nodes(const QuantizationInfo& q, const FixedScales& f, std::span<const anim::Transform> locals,
                    std::span<const anim::Vec3> rest, std::span<QuantizedNode> out) {
#if defined(POSECAST_HAVE_SSE)
  if (anim::simd_path() == anim::SimdPath::kAvx2) return quantize_avx2(q, f, locals.data(), rest.data(), out.data(), out.size());
  return quantize_sse(q, f, locals.data(), rest.data(), out.data(), out.size());
#else
  for (std::size_t i = 0; i < out.size(); ++i) out[i] = quantize_node(q, f, locals[i], rest[i]);
#endif
}

bool dequantize_nodes(const QuantizationInfo& q, std::span<const QuantizedNode> nodes, std::span<const anim::Vec3> rest,
                      std::span<anim::Transform> out) {
#if defined(POSECAST_HAVE_SSE)
  if (anim::simd_path() == anim::SimdPath::kAvx2)
    return dequantize_avx2(q, nodes.data(), rest.data(), out.data(), nodes.size());
  return dequantize_sse(q, nodes.data(), rest.data(), out.data(), nodes.size());
#else
  for (std::size_t i = 0; i < nodes.size(); ++i) out[i] = dequantize_node(q, nodes[i], rest[i]);
  return finite_scales(nodes);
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
