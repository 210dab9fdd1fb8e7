// TRS_Q codecs against the analytic bounds stated in PROTOCOL.md:
// rotation <= 0.009 degrees (15 bits), translation <= range / (2^16 - 1) / 2
// per axis, half floats per IEEE 754 binary16.
#include <cmath>
#include <cstring>
#include <limits>
#include <numeric>
#include <random>

#include <gtest/gtest.h>

#include "proto/bit_io.h"
#include "proto/framing.h"
#include "proto/pose_frame.h"
#include "proto/quantize.h"
#include "proto/trs_q.h"
#include "tests/support/simd_paths.h"

using namespace posecast::proto;
using namespace posecast::anim;

namespace {

constexpr float kRotationBoundDeg = 0.009f;

float error_deg(Quat q, unsigned bits = kDefaultRotationBits) {
  const Quat d = decode_smallest_three(encode_smallest_three(q, bits), bits);
  EXPECT_NEAR(length(d), 1.0f, 1e-6f);
  EXPECT_GE(d.w, 0.0f);
  return angle_between(d, normalize(q)) * 180.0f / kPi;
}

}  // namespace

TEST(SmallestThree, RandomRotationsWithinBound) {
  std::mt19937 rng(1);
  std::normal_distribution<float> g;
  float worst = 0;
  for (int i = 0; i < 100000; ++i) worst = std::max(worst, error_deg(Quat{g(rng), g(rng), g(rng), g(rng)}));
  EXPECT_LE(worst, kRotationBoundDeg);
  RecordProperty("worst_deg", std::to_string(worst));
}

TEST(SmallestThree, AdversarialRotationsWithinBound) {
  const float h = std::sqrt(0.5f);
  std::vector<Quat> cases = {
      {0, 0, 0, 1}, {0, 0, 0, -1}, {1, 0, 0, 0}, {0, 0, 1, 0},         // identity, half turns (w = 0)
      {h, h, 0, 0}, {h, -h, 0, 0}, {0, h, 0, h}, {0, 0, -h, h},         // two components at 1/sqrt2: ties
      {0.5f, 0.5f, 0.5f, 0.5f}, {-0.5f, 0.5f, -0.5f, 0.5f},            // four-way ties
      {1e-4f, -1e-4f, 2e-5f, 1}, {0, 0, 1e-7f, 1},                      // near identity
      {h + 1e-4f, h - 1e-4f, 0, 0}, {0.7071f, 0, 0.7071f, 1e-3f},       // just across the tie
  };
  std::mt19937 rng(2);
  std::uniform_real_distribution<float> tiny(-1e-3f, 1e-3f);
  for (int i = 0; i < 2000; ++i) {  // w ~ 0 and pairs near +-1/sqrt2 with noise
    cases.push_back({h + tiny(rng), (i % 2 ? -h : h) + tiny(rng), tiny(rng), tiny(rng)});
    cases.push_back({tiny(rng), 1 + tiny(rng), tiny(rng), tiny(rng)});
  }
  for (const Quat& q : cases) EXPECT_LE(error_deg(q), kRotationBoundDeg) << q.x << " " << q.y << " " << q.z << " " << q.w;
  // q and -q encode to the same bits (largest component made positive).
  const Quat q = normalize(Quat{0.1f, -0.7f, 0.2f, 0.3f});
  const SmallestThree a = encode_smallest_three(q, 15), b = encode_smallest_three(scale(q, -1), 15);
  EXPECT_EQ(a.largest, b.largest);
  for (int i = 0; i < 3; ++i) EXPECT_EQ(a.c[i], b.c[i]);
}

TEST(FixedPoint, ErrorWithinHalfStep) {
  const float lo = -1.25f, hi = 2.5f;
  const float half_step = (hi - lo) / float((1u << 16) - 1) / 2;
  std::mt19937 rng(3);
  std::uniform_real_distribution<float> u(lo, hi);
  for (int i = 0; i < 10000; ++i) {
    const float v = u(rng);
    EXPECT_LE(std::fabs(decode_fixed(encode_fixed(v, lo, hi, 16), lo, hi, 16) - v), half_step * 1.01f);
  }
  EXPECT_EQ(decode_fixed(encode_fixed(lo, lo, hi, 16), lo, hi, 16), lo);
  EXPECT_EQ(decode_fixed(encode_fixed(hi, lo, hi, 16), lo, hi, 16), hi);
  EXPECT_EQ(encode_fixed(99.0f, lo, hi, 16), 65535u);  // clamped
  EXPECT_EQ(decode_fixed(0, 3.0f, 3.0f, 16), 3.0f);    // empty range: exact
}

// Issue 9, item 5: the encoder rounded in float and missed the stated bound
// by up to 0.35 % of a step. The reference is PROTOCOL.md's formula in double:
// with steps = 2^B - 1, the chosen k decodes to lo + k / steps * (hi - lo),
// which lies within (hi - lo) / steps / 2 of v; the f32 decoder returns that
// value rounded to the nearest float (half an ulp more at most).
TEST(FixedPoint, EncoderMeetsStatedBoundInDouble) {
  const struct { float lo, hi; } ranges[] = {
      {-1.0f, 1.0f}, {-1.25f, 2.5f}, {-0.7500008f, 0.7500008f} /* a demo-like padded box */,
      {1000.0f, 1001.5f} /* far from 0: floats coarser than a 16-bit step */, {-3e-4f, 5e-4f}, {0.0f, 1e4f}};
  std::mt19937 rng(4);
  double worst_ratio = 0;
  for (const unsigned bits : {8u, 12u, 16u, 20u, 24u}) {
    for (const auto& range_bounds : ranges) {
      const float lo = range_bounds.lo, hi = range_bounds.hi;  // not a structured binding: clang 14 cannot capture one
      const double steps = double((1u << bits) - 1);
      const double range = double(hi) - double(lo);
      const double bound = range / steps / 2;
      auto check = [&](float v) {
        if (!(v >= lo && v <= hi)) return;  // the bound is stated for values within the bounds
        const uint32_t k = encode_fixed(v, lo, hi, bits);
        ASSERT_LE(k, uint32_t(steps));
        const double decoded = double(lo) + double(k) / steps * range;  // the spec's formula
        const double err = std::fabs(decoded - double(v));
        worst_ratio = std::max(worst_ratio, err / bound);
        EXPECT_LE(err, bound + 1e-12 * range) << "B=" << bits << " [" << lo << ", " << hi << "] v=" << v << " k=" << k;
        const float f = decode_fixed(k, lo, hi, bits);
        const double half_ulp = (double(std::nextafter(std::fabs(f), INFINITY)) - std::fabs(f)) / 2;
        EXPECT_LE(std::fabs(double(f) - decoded), half_ulp + 1e-12 * range) << "B=" << bits << " k=" << k;
      };
      std::uniform_real_distribution<float> u(lo, hi);
      for (int i = 0; i < 4000; ++i) check(u(rng));
      // Worst cases: the midpoints between two steps (and the floats either
      // side of them), where rounding decides, and both ends.
      std::uniform_int_distribution<uint32_t> step(0, uint32_t(steps) - 1);
      for (int i = 0; i < 4000; ++i) {
        const uint32_t k = i < 64 ? uint32_t(steps) - 1 - uint32_t(i) : step(rng);  // also the top, where float k is coarsest
        const float mid = float(double(lo) + (double(k) + 0.5) / steps * range);
        check(mid);
        check(std::nextafter(mid, INFINITY));
        check(std::nextafter(mid, -INFINITY));
      }
      check(lo);
      check(hi);
    }
  }
  RecordProperty("worst_error_over_bound", std::to_string(worst_ratio));
}

TEST(HalfFloat, KnownBitPatterns) {
  // IEEE 754 binary16 reference values.
  EXPECT_EQ(float_to_half(1.0f), 0x3C00);
  EXPECT_EQ(float_to_half(-2.0f), 0xC000);
  EXPECT_EQ(float_to_half(65504.0f), 0x7BFF);
  EXPECT_EQ(float_to_half(1e6f), 0x7C00);           // overflow -> inf
  EXPECT_EQ(float_to_half(0.0f), 0x0000);
  EXPECT_EQ(float_to_half(5.9604645e-8f), 0x0001);  // smallest subnormal
  EXPECT_EQ(float_to_half(0.1f), 0x2E66);           // 0.0999755859375
  EXPECT_EQ(float_to_half(1.0f + 1.0f / 2048), 0x3C00);  // tie rounds to even
  EXPECT_EQ(float_to_half(1.0f + 3.0f / 2048), 0x3C02);
  EXPECT_EQ(half_to_float(0x3555), 0.333251953125f);
  EXPECT_EQ(half_to_float(0x0001), 5.9604645e-8f);
  EXPECT_TRUE(std::isinf(half_to_float(0x7C00)));
  for (float f : {0.5f, 1.5f, 2.75f, 0.25f, 1000.0f}) EXPECT_EQ(half_to_float(float_to_half(f)), f);
  // Relative error of a normal half is at most 2^-11.
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> u(0.01f, 100.0f);
  for (int i = 0; i < 10000; ++i) {
    const float f = u(rng);
    EXPECT_LE(std::fabs(half_to_float(float_to_half(f)) - f) / f, 1.0f / 2048);
  }
}

// The batched TRS_Q quantiser (on each SIMD path, below) and the branch-free
// entry writer against the scalar encoder as it was written before them:
// quantize_node per node, then each field put only when the entry carries it.
namespace {

template <typename Sink>
void write_entry_with_branches(Sink& out, const QuantizationInfo& q, const QuantizedNode& n) {
  out.put(n.flags, kFlagBits);
  for (uint32_t c : n.rotation) out.put(c, q.rotation_bits);
  if (n.has_translation())
    for (uint32_t c : n.translation) out.put(c, q.translation_bits);
  if (n.has_scale())
    for (uint16_t c : n.scale) out.put(c, kHalfBits);
}

// Random nodes with every mix the encoder branches on: translation at or off
// its rest value, unit or non-unit scale, rotations near ties between
// components, negative largest components, unnormalised quaternions.
struct RandomNodes {
  std::vector<Transform> locals;
  std::vector<Vec3> rest;
  RandomNodes(std::size_t n, std::mt19937& rng) {
    std::uniform_real_distribution<float> u(-2, 2);
    std::normal_distribution<float> g;
    std::uniform_int_distribution<int> pick(0, 3);
    for (std::size_t i = 0; i < n; ++i) {
      Transform t;
      t.rotation = {g(rng), g(rng), g(rng), g(rng)};
      if (pick(rng) == 0) t.rotation = {0.5f, -0.5f, 0.5f, -0.5f};  // four-way tie
      if (pick(rng) == 0) t.rotation = {0.70710678f, 0.0f, -0.70710678f, 0.01f};  // two-way tie
      const Vec3 r{u(rng), u(rng), u(rng)};
      t.translation = pick(rng) == 0 ? r : Vec3{u(rng) * 1.5f, u(rng), u(rng)};  // some outside the bounds
      t.scale = pick(rng) < 2 ? Vec3{1, 1, 1} : Vec3{u(rng), 1, 70000.0f * float(pick(rng))};  // incl. half overflow
      locals.push_back(t);
      rest.push_back(r);
    }
  }
};

}  // namespace

// The batched codec on each SIMD path (simd_path(): four nodes at a time on
// SSE2, eight on AVX2) against the scalar one.
class TrsQBatchPath : public testing::TestWithParam<posecast::anim::SimdPath> {};

// Every count up to three blocks of eight (every overlap of a last block,
// whose first nodes the kernels compute again), and 64.
const std::vector<std::size_t> kNodeCounts = [] {
  std::vector<std::size_t> counts(25);
  std::iota(counts.begin(), counts.end(), 1);
  counts.push_back(64);
  return counts;
}();
INSTANTIATE_TEST_SUITE_P(Simd, TrsQBatchPath, testing::ValuesIn(posecast::test::kAllSimdPaths),
                         posecast::test::simd_path_name);

// Nodes from a pool of edge values for every field: zeros of both signs,
// subnormals, quaternions whose squared length underflows to 0, infinities
// and NaN.
std::vector<Transform> edge_nodes(std::size_t n, std::mt19937& rng) {
  const float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
  const float pool[] = {0.0f, -0.0f, 1e-40f, -1e-40f, 1.4e-45f, 1e-30f, 1.0f, -1.0f, 0.5f, 3.0f, -3.0f, 70000.0f, inf, -inf, nan};
  auto pick = [&] { return pool[rng() % std::size(pool)]; };
  std::vector<Transform> out(n);
  for (Transform& t : out) {
    t.rotation = {pick(), pick(), pick(), pick()};
    t.translation = {pick(), pick(), pick()};
    t.scale = rng() % 2 ? Vec3{1, 1, 1} : Vec3{pick(), pick(), pick()};
  }
  return out;
}

TEST_P(TrsQBatchPath, QuantizeNodesMatchesScalarQuantizerOnEdgeValues) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  std::mt19937 rng(19);
  // Found by review: the SSE path took a NaN's sign bit for the largest
  // component's sign, the scalar path compares it with 0.
  const std::vector<Transform> found = {{{0, 0, 0}, {0, -0.0f, 0, 1e-40f}, {1, 1, 1}},
                                        {{0, 0, 0}, {0, -0.0f, 1.4e-45f, 1.4e-45f}, {1, 1, 1}},
                                        {{0, 0, 0}, {0, 0, 0, 1e-30f}, {1, 1, 1}}};
  const float nan = std::numeric_limits<float>::quiet_NaN();
  const QuantizationInfo bounds[] = {{15, 16, {-2, -2, -2}, {2, 2, 1}},
                                     {15, 16, {-2, 1, -2}, {2, 1, 1}},      // an empty axis
                                     {15, 16, {-2, 2, nan}, {2, -1, 1}},    // reversed and NaN
                                     {8, 24, {-1e30f, 0, -1}, {1e30f, 1e-30f, 1}}};
  for (const QuantizationInfo& q : bounds) {
    const FixedScales f(q);
    for (int trial = 0; trial < 50; ++trial) {
      const std::vector<Transform> locals = trial == 0 ? found : edge_nodes(1 + rng() % 9, rng);
      std::vector<Vec3> rest(locals.size());
      for (std::size_t i = 0; i < rest.size(); ++i) rest[i] = rng() % 2 ? locals[i].translation : Vec3{0, 0, 0};
      std::vector<QuantizedNode> batch(locals.size());
      quantize_nodes(q, f, locals, rest, batch);
      for (std::size_t i = 0; i < locals.size(); ++i)
        ASSERT_EQ(batch[i], quantize_node(q, f, locals[i], rest[i])) << "trial " << trial << " node " << i;
    }
  }
}

// The scales' binary16 conversion (F16C on AVX2) against float_to_half: every
// binary16 value as a float, its neighbours, the midpoints to the next value
// (ties round to even) and theirs, the overflow boundary, and NaNs of every
// payload binary16 has, with both signs.
TEST_P(TrsQBatchPath, QuantizeNodesConvertScalesAsFloatToHalf) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  std::vector<float> scales;
  for (uint32_t h = 0; h < 65536; ++h) {
    const float f = half_to_float(uint16_t(h));
    scales.push_back(f);
    if (std::isnan(f) || std::isinf(f)) continue;
    const uint32_t up = (h & 0x7FFFu) == 0x7BFFu ? 0 : h + 1;  // past the largest finite: 65536, where inf starts
    const double next = up ? double(half_to_float(uint16_t(up))) : std::copysign(65536.0, double(f));
    const float mid = float((double(f) + next) / 2);  // exact: 12 significant bits
    const float inf = std::numeric_limits<float>::infinity();
    scales.insert(scales.end(), {std::nextafter(f, -inf), std::nextafter(f, inf), mid, std::nextafter(mid, -inf),
                                 std::nextafter(mid, inf)});
  }
  const QuantizationInfo q{15, 16, {-2, -2, -2}, {2, 2, 2}};
  const FixedScales f(q);
  std::vector<Transform> locals((scales.size() + 2) / 3);
  for (std::size_t i = 0; i < scales.size(); ++i) (&locals[i / 3].scale.x)[i % 3] = scales[i];
  const std::vector<Vec3> rest(locals.size());
  std::vector<QuantizedNode> batch(locals.size());
  for (std::size_t i = 0; i < locals.size(); i += 64) {  // in frames of 64 nodes, as encode_pose's chunks
    const std::size_t n = std::min<std::size_t>(64, locals.size() - i);
    quantize_nodes(q, f, std::span(locals).subspan(i, n), std::span(rest).subspan(i, n), std::span(batch).subspan(i, n));
  }
  for (std::size_t i = 0; i < locals.size(); ++i)
    ASSERT_EQ(batch[i], quantize_node(q, f, locals[i], rest[i]))
        << "node " << i << ": " << locals[i].scale.x << " " << locals[i].scale.y << " " << locals[i].scale.z;
}

TEST_P(TrsQBatchPath, QuantizeNodesMatchesScalarQuantizerBitForBit) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  std::mt19937 rng(14);
  for (unsigned rotation_bits : {kMinRotationBits, kDefaultRotationBits, kMaxRotationBits})
    for (unsigned translation_bits : {kMinTranslationBits, kDefaultTranslationBits, kMaxTranslationBits})
      for (std::size_t n : kNodeCounts) {
        const QuantizationInfo q{uint8_t(rotation_bits), uint8_t(translation_bits), {-2, -2, -2}, {2, 2, 1}};
        const FixedScales f(q);
        const RandomNodes nodes(n, rng);
        std::vector<QuantizedNode> batch(n);
        quantize_nodes(q, f, nodes.locals, nodes.rest, batch);
        for (std::size_t i = 0; i < n; ++i)
          ASSERT_EQ(batch[i], quantize_node(q, f, nodes.locals[i], nodes.rest[i]))
              << "node " << i << " of " << n << ", R=" << rotation_bits << " B=" << translation_bits;
      }
}

// At every width pair: the translation is one group where 3 B <= 64 bits
// and two above (B = 22 to 24).
TEST(TrsQBatch, BranchFreeWriterMatchesBranchingWriterBitForBit) {
  std::mt19937 rng(15);
  for (unsigned rotation_bits = kMinRotationBits; rotation_bits <= kMaxRotationBits; ++rotation_bits)
    for (unsigned translation_bits = kMinTranslationBits; translation_bits <= kMaxTranslationBits; ++translation_bits) {
      const QuantizationInfo q{uint8_t(rotation_bits), uint8_t(translation_bits), {-2, -2, -2}, {2, 2, 2}};
      const FixedScales f(q);
      const RandomNodes nodes(50, rng);
      std::vector<std::byte> a(4096), b(4096);
      BitWriter wa(a), wb(b);
      BitCounter count;
      for (std::size_t i = 0; i < nodes.locals.size(); ++i) {
        const QuantizedNode n = quantize_node(q, f, nodes.locals[i], nodes.rest[i]);
        write_trs_q_entry(wa, q, n);
        write_trs_q_entry(count, q, n);
        write_entry_with_branches(wb, q, n);
      }
      const std::size_t size = wa.finish();
      ASSERT_EQ(size, wb.finish()) << "R=" << rotation_bits << " B=" << translation_bits;
      EXPECT_EQ(size, count.finish());
      ASSERT_TRUE(std::equal(a.begin(), a.begin() + std::ptrdiff_t(size), b.begin()))
          << "R=" << rotation_bits << " B=" << translation_bits;
    }
}

// put_block's register sink (what encode_pose writes TRS_Q entries with)
// against put_wide on the checked writer: random widths 0..64, starting at
// every fill, ending on either side of a word.
TEST(TrsQBatch, PutBlockWritesWhatCheckedPutsWrite) {
  std::mt19937_64 rng(16);
  for (int trial = 0; trial < 2000; ++trial) {
    std::vector<std::pair<uint64_t, unsigned>> fields(1 + rng() % 6);
    for (auto& [v, bits] : fields) {
      bits = unsigned(rng() % 65);
      v = bits == 64 ? rng() : rng() & ((1ull << bits) - 1);
    }
    const unsigned lead = unsigned(rng() % 32), tail = unsigned(rng() % 33);
    std::vector<std::byte> a(128), b(128);
    BitWriter checked(a), blocked(b);
    checked.put(0x5A5A5A5Au, lead);
    blocked.put(0x5A5A5A5Au, lead);
    for (auto [v, bits] : fields) checked.put_wide(v, bits);
    blocked.put_block(fields.size() * 64, [&](auto& sink) {
      for (auto [v, bits] : fields) sink.put_wide(v, bits);
    });
    checked.put(0xFFFFFFFFu, tail);
    blocked.put(0xFFFFFFFFu, tail);
    const std::size_t size = checked.finish();
    ASSERT_EQ(blocked.finish(), size) << trial;
    ASSERT_TRUE(std::equal(a.begin(), a.begin() + std::ptrdiff_t(size), b.begin())) << trial;
  }
}

// The batched TRS_Q dequantiser against dequantize_node, bit for bit, on
// random entries of every shape: components above 2^bits - 1 (the scalar
// decoder clamps them, 2^31 and above included), every largest index, random
// binary16 scales (every one of the 65536 in the next test), every
// translation width, and axes whose range is empty, reversed, NaN or
// infinite.
TEST_P(TrsQBatchPath, DequantizeNodesMatchesScalarDequantizerBitForBit) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  std::mt19937 rng(17);
  const float inf = std::numeric_limits<float>::infinity(), nan = std::numeric_limits<float>::quiet_NaN();
  const std::pair<Vec3, Vec3> ranges[] = {{{-2, -1, 0}, {2, 1, 3}},     {{-2, -1, 0}, {2, -1, 3}},
                                          {{-2, 1, 0}, {2, -1, 3}},     {{nan, -1, 0}, {2, 1, nan}},
                                          {{-inf, -1, 0}, {2, 1, inf}}};
  for (unsigned rotation_bits : {kMinRotationBits, kDefaultRotationBits, kMaxRotationBits})
    for (unsigned translation_bits : {kMinTranslationBits, kDefaultTranslationBits, kMaxTranslationBits})
      for (const auto& [lo, hi] : ranges)
        for (std::size_t n : kNodeCounts) {
          const QuantizationInfo q{uint8_t(rotation_bits), uint8_t(translation_bits), lo, hi};
          auto field = [&](unsigned bits) { return rng() % 8 == 0 ? uint32_t(rng()) : uint32_t(rng() % (1u << bits)); };
          std::vector<QuantizedNode> nodes(n);
          std::vector<Vec3> rest(n);
          for (std::size_t i = 0; i < n; ++i) {
            QuantizedNode& node = nodes[i];
            node.flags = uint8_t(rng() & 15);
            for (uint32_t& c : node.rotation) c = field(rotation_bits);
            for (uint32_t& c : node.translation) c = node.has_translation() ? field(translation_bits) : 0;
            for (uint16_t& c : node.scale) c = node.has_scale() ? uint16_t(rng()) : 0;
            rest[i] = {float(i), -float(i), 0.5f};
          }
          std::vector<Transform> batch(n);
          const bool finite = dequantize_nodes(q, nodes, rest, batch);
          bool want_finite = true;  // the scales dequantize_node decodes (1 where none is carried)
          for (std::size_t i = 0; i < n; ++i) {
            const Transform want = dequantize_node(q, nodes[i], rest[i]);
            ASSERT_EQ(std::memcmp(&batch[i], &want, sizeof want), 0)
                << "node " << i << " of " << n << ", R=" << rotation_bits << " B=" << translation_bits;
            want_finite &= std::isfinite(want.scale.x) && std::isfinite(want.scale.y) && std::isfinite(want.scale.z);
          }
          ASSERT_EQ(finite, want_finite) << n << " nodes";
        }
}

// POSE frames of every node count up to 110 (chunks of 32 and what
// QuantizedChunk::size_at cuts before a short last chunk: 33 to 39, 65 to
// 71, 97 to 103): each entry is what quantize_node and the per-field writer
// give for its node, and each decoded node what dequantize_node gives for
// that entry.
TEST_P(TrsQBatchPath, PoseFramesCodeEveryNodeAsTheScalarCodecAtEveryCount) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  std::mt19937 rng(18);
  const QuantizationInfo q{kDefaultRotationBits, kDefaultTranslationBits, {-2, -2, -2}, {2, 2, 2}};
  const FixedScales f(q);
  const PoseHeader h{.encoding = Encoding::kTrsQ, .space = Space::kLocal};
  for (std::size_t n = 1; n <= 110; ++n) {
    RandomNodes nodes(n, rng);
    for (Transform& t : nodes.locals) t.scale.z = std::min(t.scale.z, 3.0f);  // finite as binary16, to decode
    PoseLayout layout;
    layout.node_count = layout.joint_count = uint16_t(n);
    layout.quantization = q;
    layout.rest_translations = nodes.rest;
    std::vector<std::byte> frame(max_pose_bytes(layout, Encoding::kTrsQ)), want(frame.size());
    const auto size = encode_pose(layout, h, {nodes.locals, {}}, frame);
    ASSERT_TRUE(size) << n;
    BitWriter w(want);
    std::vector<QuantizedNode> entries;
    for (std::size_t i = 0; i < n; ++i) {
      entries.push_back(quantize_node(q, f, nodes.locals[i], nodes.rest[i]));
      write_entry_with_branches(w, q, entries.back());
    }
    const std::size_t payload = w.finish(), offset = kHeaderBytes + kPoseHeaderBytes;
    ASSERT_EQ(*size, offset + payload) << n << " nodes";
    ASSERT_TRUE(std::equal(want.begin(), want.begin() + std::ptrdiff_t(payload), frame.begin() + std::ptrdiff_t(offset)))
        << n << " nodes";
    std::vector<Transform> decoded(n);
    const auto body = split_message(std::span(frame).first(*size));
    ASSERT_TRUE(body);
    ASSERT_TRUE(decode_pose(layout, body->body, {decoded, {}})) << n << " nodes";
    for (std::size_t i = 0; i < n; ++i) {
      const Transform expect = dequantize_node(q, entries[i], nodes.rest[i]);
      ASSERT_EQ(std::memcmp(&decoded[i], &expect, sizeof expect), 0) << "node " << i << " of " << n;
    }
  }
}

// Every binary16 value as a scale, through the batch and the scalar decoder.
TEST_P(TrsQBatchPath, DequantizeNodesDecodesEveryHalfAsTheScalarDecoder) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  const QuantizationInfo q{15, 16, {-2, -2, -2}, {2, 2, 2}};
  std::vector<QuantizedNode> nodes(65536 / 3 + 1);
  for (std::size_t i = 0; i < nodes.size(); ++i) {
    nodes[i].flags = 2;  // scale only
    for (std::size_t k = 0; k < 3; ++k) nodes[i].scale[k] = uint16_t(3 * i + k);  // wraps once, past 65535
  }
  const std::vector<Vec3> rest(nodes.size());
  std::vector<Transform> batch(nodes.size());
  EXPECT_FALSE(dequantize_nodes(q, nodes, rest, batch));
  for (std::size_t i = 0; i < nodes.size(); ++i) {
    const Transform want = dequantize_node(q, nodes[i], rest[i]);
    ASSERT_EQ(std::memcmp(&batch[i].scale, &want.scale, sizeof want.scale), 0) << "halves from " << 3 * i;
  }
}

// dequantize_nodes' finiteness: every binary16 value in one component of one
// node, at every lane of the first, middle and overlapping last block, among
// unit scales; false exactly when the value's exponent is all ones
// (PROTOCOL.md: infinity or NaN) and the node carries its scale.
TEST_P(TrsQBatchPath, DequantizeNodesFindsEveryNonFiniteCarriedScale) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  const QuantizationInfo q{15, 16, {-2, -2, -2}, {2, 2, 2}};
  for (uint32_t half = 0; half < 65536; ++half) {
    const std::size_t n = kNodeCounts[half % kNodeCounts.size()], at = half / 7 % n, component = half / 3 % 3;
    const bool carried = half % 5 != 0;
    std::vector<QuantizedNode> nodes(n);
    for (QuantizedNode& node : nodes) node.flags = 2, node.scale[0] = node.scale[1] = node.scale[2] = 0x3C00;  // 1.0
    nodes[at].scale[component] = uint16_t(half);
    if (!carried) nodes[at].flags = 0;  // a stray value where no scale is carried
    const std::vector<Vec3> rest(n);
    std::vector<Transform> out(n);
    const bool want = !carried || (half & 0x7C00u) != 0x7C00u;
    ASSERT_EQ(dequantize_nodes(q, nodes, rest, out), want) << "half " << half << " at node " << at << " of " << n;
  }
}

namespace {

// The stream's definition read one bit at a time (bit_io.h): `n` bits from
// bit `bit`, least significant first; bit i is bit i mod 8 of byte i / 8.
uint64_t bits_at(std::span<const std::byte> buf, std::size_t bit, unsigned n) {
  uint64_t v = 0;
  for (unsigned k = 0; k < n; ++k) v |= (uint64_t(uint8_t(buf[(bit + k) / 8])) >> ((bit + k) % 8) & 1u) << k;
  return v;
}

}  // namespace

// BitReader (its 64-bit window, and the byte loop in the last 7 bytes)
// against the stream's definition read one bit at a time: bit i is bit
// i mod 8 of byte i / 8, values least significant bit first. Random widths
// from random positions in buffers of every length up to 64 bytes, through
// the end: the same values while they fit, false from the first that does
// not (and after it), bytes consumed counting a partly read byte.
TEST(BitReader, ReadsWhatTheBitOrderDefinesUpToTheEnd) {
  std::mt19937_64 rng(18);
  std::vector<std::byte> buf(64);
  for (auto& b : buf) b = std::byte(rng());
  for (int trial = 0; trial < 4000; ++trial) {
    const std::size_t size = rng() % 65;
    BitReader in{std::span<const std::byte>(buf).first(size)};
    std::size_t bit = 0;
    bool ended = false;
    for (int field = 0; field < 12; ++field) {
      const bool narrow = rng() % 2 == 0;  // get (<= 32) or get_wide (<= 56), width 0 included
      const unsigned bits = unsigned(rng() % (narrow ? 33 : 57));
      const bool fits = !ended && bit + bits <= size * 8;
      const uint64_t want = fits ? bits_at(buf, bit, bits) : 0;
      uint64_t got = 0;
      bool ok;
      if (narrow) {
        uint32_t v = 0;
        ok = in.get(bits, v);
        got = v;
      } else {
        ok = in.get_wide(bits, got);
      }
      ASSERT_EQ(ok, fits) << trial << " field " << field << " at bit " << bit << " of " << size * 8;
      if (!fits) {
        ended = true;
        continue;
      }
      ASSERT_EQ(got, want) << trial << " field " << field << " width " << bits << " at bit " << bit;
      bit += bits;
      ASSERT_EQ(in.bytes_consumed(), (bit + 7) / 8) << trial;
    }
    EXPECT_EQ(in.ok(), !ended);
  }
}

// The ends the random test reaches only by chance: a read of exactly the bits
// left, width 0 at the end, one bit past it (false, and false after), and
// wide reads at bit offset 7 through the window and through the byte loop.
TEST(BitReader, ReadsExactlyToTheEndAndNoFurther) {
  std::vector<std::byte> buf(16);
  for (std::size_t i = 0; i < buf.size(); ++i) buf[i] = std::byte(0x11 * i + 0x0F);
  BitReader in{std::span<const std::byte>(buf)};
  uint64_t v;
  ASSERT_TRUE(in.get_wide(7, v));
  ASSERT_TRUE(in.get_wide(56, v));  // bit 7, 8 bytes remain at byte 0: the window
  EXPECT_EQ(v, bits_at(buf, 7, 56));
  ASSERT_TRUE(in.get_wide(8, v));  // to bit 71
  ASSERT_TRUE(in.get_wide(48, v));  // bit 71, byte 8: exactly 8 bytes remain
  EXPECT_EQ(v, bits_at(buf, 71, 48));
  ASSERT_TRUE(in.get_wide(2, v));  // bit 119, byte 14: the byte loop
  ASSERT_TRUE(in.get_wide(7, v));  // exactly the last 7 bits
  EXPECT_EQ(v, bits_at(buf, 121, 7));
  EXPECT_EQ(in.bytes_consumed(), 16u);
  EXPECT_TRUE(in.get_wide(0, v));
  EXPECT_FALSE(in.get_wide(1, v));
  EXPECT_FALSE(in.get_wide(0, v));
  EXPECT_FALSE(in.ok());

  BitReader tail{std::span<const std::byte>(buf).subspan(9)};  // 7 bytes: only the byte loop
  ASSERT_TRUE(tail.get_wide(7, v));
  ASSERT_TRUE(tail.get_wide(42, v));
  EXPECT_EQ(v, bits_at(buf, 9 * 8 + 7, 42));
  EXPECT_FALSE(tail.get_wide(8, v));  // 7 bits left
}

// read_trs_q_entry against PROTOCOL.md §6's entry layout, read bit by bit
// (bits_at): flags, three rotation components, then the translation and the
// scale when the flags carry them. Every width pair, so both ways the reader
// takes a group (one window when it fits, else two) are read; random bytes,
// so every flag combination, and the end of the buffer at every offset.
TEST(TrsQEntry, ReaderFollowsTheEntryLayoutAtEveryWidth) {
  std::mt19937 rng(18);
  std::vector<std::byte> buf(200);
  for (unsigned r = kMinRotationBits; r <= kMaxRotationBits; ++r)
    for (unsigned b = kMinTranslationBits; b <= kMaxTranslationBits; ++b) {
      for (std::byte& x : buf) x = std::byte(rng());
      const QuantizationInfo q{uint8_t(r), uint8_t(b), {-1, -1, -1}, {1, 1, 1}};
      BitReader in{std::span<const std::byte>(buf)};
      std::size_t bit = 0;
      for (int entry = 0;; ++entry) {
        QuantizedNode want;
        const std::size_t end = buf.size() * 8;
        want.flags = bit + kFlagBits <= end ? uint8_t(bits_at(buf, bit, kFlagBits)) : 0;
        const std::size_t bits = kFlagBits + 3 * r + (want.has_translation() ? 3 * b : 0) + (want.has_scale() ? 48 : 0);
        QuantizedNode got;
        const bool read = read_trs_q_entry(in, q, got);
        if (bit + bits > end) {
          EXPECT_FALSE(read) << "R=" << r << " B=" << b << " entry " << entry;
          break;
        }
        ASSERT_TRUE(read) << "R=" << r << " B=" << b << " entry " << entry;
        std::size_t at = bit + kFlagBits;
        for (uint32_t& c : want.rotation) c = uint32_t(bits_at(buf, at, r)), at += r;
        if (want.has_translation())
          for (uint32_t& c : want.translation) c = uint32_t(bits_at(buf, at, b)), at += b;
        if (want.has_scale())
          for (uint16_t& c : want.scale) c = uint16_t(bits_at(buf, at, 16)), at += 16;
        ASSERT_EQ(got, want) << "R=" << r << " B=" << b << " entry " << entry;
        bit += bits;
        EXPECT_EQ(in.bytes_consumed(), (bit + 7) / 8);
      }
    }
}

// binary16's boundaries: the largest finite (0x7BFF, 65504) passes, infinity
// and NaN of either sign do not; a scale not carried is not looked at.
TEST(TrsQEntry, FiniteScalesAtTheHalfFloatBoundaries) {
  auto with = [](uint16_t half, bool carried) {
    QuantizedNode n;
    n.flags = carried ? 2 : 0;
    n.scale[1] = half;
    return finite_scales(std::span(&n, 1));
  };
  EXPECT_TRUE(with(0x7BFF, true));
  EXPECT_TRUE(with(0xFBFF, true));
  EXPECT_TRUE(with(0x0001, true));
  EXPECT_FALSE(with(0x7C00, true));
  EXPECT_FALSE(with(0xFC00, true));
  EXPECT_FALSE(with(0x7E00, true));
  EXPECT_FALSE(with(0x7C01, true));
  EXPECT_TRUE(with(0x7C00, false));
}
