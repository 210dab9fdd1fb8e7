// SamplingJob against hand-computed values: keys, lerp, slerp, step, the glTF
// Hermite spline, holds before/after the keys, cursor seeks, and time wrapping.
#include <bit>
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "anim/clip.h"
#include "anim/gltf_import.h"
#include "anim/playback.h"
#include "anim/rig_document.h"
#include "anim/sampling.h"
#include "anim/simd_path.h"
#include "tests/support/simd_paths.h"

using namespace posecast::anim;

namespace {

struct OneNode {
  Clip clip;
  SamplingContext ctx{1};
  Transform out[1];

  explicit OneNode(RawNodeChannels ch) { clip = build_clip("c", {Transform{}}, {std::move(ch)}); }
  Transform at(float t) {
    SamplingJob job{.clip = &clip, .time = t, .context = &ctx, .output = out};
    EXPECT_TRUE(job.Run());
    return out[0];
  }
};

RawTrack track(Interpolation i, std::vector<float> t, std::vector<float> v) { return {i, std::move(t), std::move(v)}; }

}  // namespace

TEST(SamplingJobValidity, EachInputFailsAlone) {
  OneNode n(RawNodeChannels{});
  Transform out[1];
  SamplingContext ctx(1), small(0);
  EXPECT_TRUE((SamplingJob{.clip = &n.clip, .time = 0, .context = &ctx, .output = out}).Validate());
  EXPECT_FALSE((SamplingJob{.clip = nullptr, .time = 0, .context = &ctx, .output = out}).Run());
  EXPECT_FALSE((SamplingJob{.clip = &n.clip, .time = 0, .context = nullptr, .output = out}).Run());
  EXPECT_FALSE((SamplingJob{.clip = &n.clip, .time = 0, .context = &small, .output = out}).Run());
  EXPECT_FALSE((SamplingJob{.clip = &n.clip, .time = 0, .context = &ctx, .output = {}}).Run());
  EXPECT_FALSE((SamplingJob{.clip = &n.clip, .time = NAN, .context = &ctx, .output = out}).Run());
}

TEST(Sampling, LinearTranslationAtAndBetweenKeys) {
  RawNodeChannels ch;
  ch.translation = track(Interpolation::kLinear, {0.5f, 1.0f, 2.0f}, {0, 0, 0, 2, 4, 6, -2, 0, 1});
  OneNode n(ch);
  EXPECT_FLOAT_EQ(n.clip.duration, 2.0f);
  // Exactly at the keys.
  EXPECT_EQ(n.at(0.5f).translation.y, 0.0f);
  EXPECT_EQ(n.at(1.0f).translation.y, 4.0f);
  EXPECT_EQ(n.at(2.0f).translation.x, -2.0f);
  // Between: 0.75 is half-way from (0,0,0) to (2,4,6); 1.5 half-way from (2,4,6) to (-2,0,1).
  EXPECT_FLOAT_EQ(n.at(0.75f).translation.z, 3.0f);
  EXPECT_FLOAT_EQ(n.at(1.5f).translation.x, 0.0f);
  EXPECT_FLOAT_EQ(n.at(1.5f).translation.z, 3.5f);
  // Before the first key its value holds; after the last, the last.
  EXPECT_EQ(n.at(0.0f).translation.y, 0.0f);
  EXPECT_EQ(n.at(5.0f).translation.z, 1.0f);
  // Rest values fill the channels that are not animated.
  EXPECT_EQ(n.at(1.0f).scale.x, 1.0f);
  EXPECT_EQ(n.at(1.0f).rotation.w, 1.0f);
}

TEST(Sampling, StepTakesTheLastKeyAtOrBefore) {
  RawNodeChannels ch;
  ch.scale = track(Interpolation::kStep, {0, 1, 2}, {1, 1, 1, 2, 2, 2, 3, 3, 3});
  OneNode n(ch);
  EXPECT_EQ(n.at(0.99f).scale.x, 1.0f);
  EXPECT_EQ(n.at(1.0f).scale.x, 2.0f);
  EXPECT_EQ(n.at(1.99f).scale.x, 2.0f);
  EXPECT_EQ(n.at(2.0f).scale.x, 3.0f);
  EXPECT_EQ(n.at(9.0f).scale.x, 3.0f);
}

TEST(Sampling, LinearRotationIsShortestArcSlerp) {
  // 0 -> 120 degrees about Y; at u = 0.25 the closed form is 30 degrees.
  const float h = 60.0f * kPi / 180.0f;
  RawNodeChannels ch;
  ch.rotation = track(Interpolation::kLinear, {0, 1}, {0, 0, 0, 1, 0, std::sin(h), 0, std::cos(h)});
  OneNode n(ch);
  for (float u : {0.0f, 0.1f, 0.25f, 0.5f, 0.9f, 1.0f}) {
    const Quat q = n.at(u).rotation;
    EXPECT_LT(angle_between(q, quat_from_axis_angle({0, 1, 0}, u * 2 * h)), 1e-5f) << u;
    EXPECT_NEAR(length(q), 1.0f, 1e-6f);
  }
  // The second key given as -q: still the short way (60 degrees at u = 0.5).
  RawNodeChannels neg;
  neg.rotation = track(Interpolation::kLinear, {0, 1}, {0, 0, 0, 1, 0, -std::sin(h), 0, -std::cos(h)});
  OneNode m(neg);
  EXPECT_LT(angle_between(m.at(0.5f).rotation, quat_from_axis_angle({0, 1, 0}, h)), 1e-5f);
}

TEST(Sampling, SlerpErrorWithinConventionOnRandomKeys) {
  // CONVENTIONS.md 7: a faster slerp is allowed where its error is <= 1e-5 rad.
  std::mt19937 rng(11);
  std::normal_distribution<float> g;
  float worst = 0;
  for (int n = 0; n < 500; ++n) {
    const Quat a = normalize(Quat{g(rng), g(rng), g(rng), g(rng)});
    const Quat b = normalize(Quat{g(rng), g(rng), g(rng), g(rng)});
    RawNodeChannels ch;
    ch.rotation = track(Interpolation::kLinear, {0, 1}, {a.x, a.y, a.z, a.w, b.x, b.y, b.z, b.w});
    OneNode node(ch);
    for (int i = 0; i <= 10; ++i) {
      const float u = i / 10.0f;
      // Closed-form slerp in double precision as the reference.
      double d = double(a.x) * b.x + double(a.y) * b.y + double(a.z) * b.z + double(a.w) * b.w;
      const double sign = d < 0 ? -1 : 1;
      d = std::fabs(d);
      const double th = std::acos(std::min(d, 1.0));
      const double wa = th < 1e-9 ? 1 - u : std::sin((1 - u) * th) / std::sin(th);
      const double wb = (th < 1e-9 ? u : std::sin(u * th) / std::sin(th)) * sign;
      const Quat ref = normalize(Quat{float(wa * a.x + wb * b.x), float(wa * a.y + wb * b.y),
                                      float(wa * a.z + wb * b.z), float(wa * a.w + wb * b.w)});
      worst = std::max(worst, angle_between(node.at(u).rotation, ref));
    }
  }
  EXPECT_LE(worst, 1e-5f);
}

TEST(Sampling, CubicSplineMatchesHandComputedHermite) {
  // Keys at t = 1 and 3 (td = 2); values 0 and 10 (x), out-tangent of key 0 = 1, in-tangent of key 1 = -2.
  // At u = 0.5: h00 = 0.5, h10 = 0.125, h01 = 0.5, h11 = -0.125
  // p = 0.5*0 + 2*0.125*1 + 0.5*10 + 2*(-0.125)*(-2) = 0.25 + 5 + 0.5 = 5.75.
  RawNodeChannels ch;
  ch.translation = track(Interpolation::kCubicSpline, {1, 3},
                         {9, 9, 9, /*v0*/ 0, 0, 0, /*b0*/ 1, 0, 0, /*a1*/ -2, 0, 0, /*v1*/ 10, 0, 0, 9, 9, 9});
  OneNode n(ch);
  EXPECT_FLOAT_EQ(n.at(2.0f).translation.x, 5.75f);
  EXPECT_FLOAT_EQ(n.at(1.0f).translation.x, 0.0f);
  EXPECT_FLOAT_EQ(n.at(3.0f).translation.x, 10.0f);
  EXPECT_FLOAT_EQ(n.at(0.0f).translation.x, 0.0f);   // before: first value (not the tangent)
  EXPECT_FLOAT_EQ(n.at(7.0f).translation.x, 10.0f);  // after: last value
}

TEST(Sampling, CubicRotationIsRenormalised) {
  const float s = std::sqrt(0.5f);
  RawNodeChannels ch;
  ch.rotation = track(Interpolation::kCubicSpline, {0, 1},
                      {0, 0, 0, 0, 0, 0, 0, 1, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, s, s, 0, 0, 0, 0});
  OneNode n(ch);
  // Zero tangents: p(u) = h00 q0 + h01 q1, at u = 0.5 both weights are 0.5 -> normalised midpoint = 45 deg.
  const Quat q = n.at(0.5f).rotation;
  EXPECT_NEAR(length(q), 1.0f, 1e-6f);
  EXPECT_LT(angle_between(q, quat_from_axis_angle({0, 0, 1}, kPi / 4)), 1e-5f);
}

TEST(Sampling, CursorHandlesForwardBackwardAndRandomSeeks) {
  std::vector<float> times, values;
  for (int k = 0; k < 100; ++k) {
    times.push_back(k * 0.1f);
    values.insert(values.end(), {float(k), 0, 0});
  }
  RawNodeChannels ch;
  ch.translation = track(Interpolation::kLinear, times, values);
  OneNode n(ch);
  std::mt19937 rng(7);
  std::uniform_real_distribution<float> u(0, 9.9f);
  for (int i = 0; i < 500; ++i) {
    // Alternate small forward steps and random jumps; the value is 10 t everywhere.
    const float t = (i % 3 == 0) ? u(rng) : std::min(9.9f, float(i % 97) * 0.033f);
    EXPECT_NEAR(n.at(t).translation.x, t * 10, 1e-3f) << t;
  }
}

TEST(Sampling, FindIntervalEdges) {
  const float t[] = {0, 1, 2, 3};
  EXPECT_EQ(find_interval(t, 4, -1.0f, 2), 0u);
  EXPECT_EQ(find_interval(t, 4, 0.5f, 2), 0u);
  EXPECT_EQ(find_interval(t, 4, 1.0f, 0), 1u);
  EXPECT_EQ(find_interval(t, 4, 2.5f, 0), 2u);
  EXPECT_EQ(find_interval(t, 4, 3.0f, 0), 2u);
  EXPECT_EQ(find_interval(t, 4, 50.0f, 1), 2u);
  EXPECT_EQ(find_interval(t, 4, 1.5f, 99), 1u);  // a stale cursor is repaired
}

TEST(Playback, WrapTimeFollowsConventions) {
  EXPECT_FLOAT_EQ(wrap_time(2.5, 2.0, WrapMode::kLoop), 0.5f);
  EXPECT_FLOAT_EQ(wrap_time(2.0, 2.0, WrapMode::kLoop), 0.0f);   // t = duration gives the pose at 0
  EXPECT_FLOAT_EQ(wrap_time(-0.5, 2.0, WrapMode::kLoop), 1.5f);  // floored for negative t
  EXPECT_FLOAT_EQ(wrap_time(-0.5, 2.0, WrapMode::kClamp), 0.0f);
  EXPECT_FLOAT_EQ(wrap_time(7.0, 2.0, WrapMode::kClamp), 2.0f);
  EXPECT_FLOAT_EQ(wrap_time(7.0, 0.0, WrapMode::kLoop), 0.0f);   // zero-length clip
  PlaybackClock clock{.time = 0.25, .rate = 2.0};
  clock.advance(0.5);
  EXPECT_DOUBLE_EQ(clock.time, 1.25);
  clock.paused = true;
  clock.advance(0.5);
  EXPECT_DOUBLE_EQ(clock.time, 1.25);
}

// Issue 9 item 4: the remainder is exact in double, but a time a hair below a
// multiple of the duration rounds up to the duration when converted to float;
// CONVENTIONS.md 6 puts a looped time in [0, duration), and the server samples
// and emits that float.
TEST(Playback, LoopedTimeStaysBelowDurationAfterFloatConversion) {
  const float below_two = 1.99999988079071044921875f;  // 2 - 2^-23, the float before 2
  for (int k = 1; k <= 1000; ++k) {
    const double t = k * 2.0 - 1e-9;  // remainder 2 - 1e-9, nearest float 2.0
    const float wrapped = wrap_time(t, 2.0, WrapMode::kLoop);
    ASSERT_EQ(wrapped, below_two) << "k = " << k;
    ASSERT_EQ(wrap_time(wrapped, 2.0, WrapMode::kLoop), wrapped) << "k = " << k;  // idempotent
  }
  // Float clip durations that are not powers of two, at the double just below k * duration.
  for (const float duration : {1.7f, 0.1f, 1.0f / 3.0f, 123.456f, 2.0f}) {
    for (int k = 1; k <= 2000; ++k) {
      const double t = std::nextafter(k * double(duration), 0.0);
      const float wrapped = wrap_time(t, duration, WrapMode::kLoop);
      ASSERT_GE(wrapped, 0.0f) << duration << " k = " << k;
      ASSERT_LT(wrapped, duration) << duration << " k = " << k;
      ASSERT_EQ(wrap_time(wrapped, duration, WrapMode::kLoop), wrapped) << duration << " k = " << k;
    }
  }
  // Clamp holds the end, so it may return the duration itself.
  EXPECT_EQ(wrap_time(2.0 - 1e-9, 2.0, WrapMode::kClamp), 2.0f);
}

// The block paths of each SIMD path (four nodes on SSE2, eight on AVX2).
class SamplingPath : public testing::TestWithParam<SimdPath> {};
INSTANTIATE_TEST_SUITE_P(Simd, SamplingPath, testing::ValuesIn(posecast::test::kAllSimdPaths),
                         posecast::test::simd_path_name);

// Nineteen nodes, so rotations go through the blocks of four or eight
// tracks and the per-node tail, with a STEP track at node 10 (its block
// falls back per node, the others do not) and without (the clip is LINEAR
// only): every node against closed-form slerp in double.
TEST_P(SamplingPath, BlocksOfRotationTracksMatchClosedFormSlerp) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  constexpr int kNodes = 19;
  for (const int step_node : {10, -1}) {  // -1: every track LINEAR (the clip's own fast path)
    std::mt19937 rng(12);
    std::normal_distribution<float> g;
    std::vector<Quat> a(kNodes), b(kNodes);
    std::vector<RawNodeChannels> channels(kNodes);
    for (int n = 0; n < kNodes; ++n) {
      a[n] = normalize(Quat{g(rng), g(rng), g(rng), g(rng)});
      b[n] = normalize(Quat{g(rng), g(rng), g(rng), g(rng)});
      const Interpolation mode = n == step_node ? Interpolation::kStep : Interpolation::kLinear;
      // Key times differ per node, so each lane has its own interval fraction.
      channels[n].rotation = track(mode, {0, 1.0f + 0.25f * float(n)}, {a[n].x, a[n].y, a[n].z, a[n].w, b[n].x, b[n].y, b[n].z, b[n].w});
    }
    const Clip clip = build_clip("c", std::vector<Transform>(kNodes), channels);
    SamplingContext ctx(kNodes);
    Transform out[kNodes];
    for (float t : {0.0f, 0.3f, 0.77f, 1.0f, 2.9f}) {
      ASSERT_TRUE((SamplingJob{.clip = &clip, .time = t, .context = &ctx, .output = out}).Run());
      for (int n = 0; n < kNodes; ++n) {
        const double u = std::min(1.0, double(t) / (1.0 + 0.25 * n));
        Quat want = n == step_node ? (u >= 1 ? b[n] : a[n]) : a[n];
        if (n != step_node) {
          double d = double(a[n].x) * b[n].x + double(a[n].y) * b[n].y + double(a[n].z) * b[n].z + double(a[n].w) * b[n].w;
          const double sign = d < 0 ? -1 : 1, th = std::acos(std::min(std::fabs(d), 1.0));
          const double wa = std::sin((1 - u) * th) / std::sin(th), wb = std::sin(u * th) / std::sin(th) * sign;
          want = normalize(Quat{float(wa * a[n].x + wb * b[n].x), float(wa * a[n].y + wb * b[n].y),
                                float(wa * a[n].z + wb * b[n].z), float(wa * a[n].w + wb * b[n].w)});
        }
        EXPECT_LE(angle_between(out[n].rotation, want), 1e-5f) << "node " << n << " t " << t << " step " << step_node;
      }
    }
  }
}

// Eleven nodes (blocks of four or eight and a tail), each with its own
// LINEAR translation and scale keys and times, with a STEP translation and a
// STEP scale in a block and without: every coordinate against a(1 - u) + b u computed here in double, and
// exactly the key at a key; the rotation untouched. The blocks' lerps are
// one SSE lerp per track.
TEST_P(SamplingPath, LinearTranslationAndScaleInEveryNodeOfABlock) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  constexpr int kNodes = 11;
  for (const int step_node : {2, -1}) {  // -1: every track LINEAR (the clip's own fast path)
    std::vector<RawNodeChannels> channels(kNodes);
    auto key = [](int n, int k, int axis, float base) { return base + float(n) * 1.5f + float(k) * (2.0f + float(axis)) - 0.25f * float(axis); };
    std::vector<float> times[kNodes];
    for (int n = 0; n < kNodes; ++n) {
      times[n] = {0.1f * float(n), 1.0f + 0.1f * float(n), 2.5f + 0.15f * float(n)};
      std::vector<float> t_values, s_values;
      for (int k = 0; k < 3; ++k)
        for (int axis = 0; axis < 3; ++axis) {
          t_values.push_back(key(n, k, axis, -3.0f));
          s_values.push_back(key(n, k, axis, 0.5f));
        }
      const Interpolation mode = n == step_node ? Interpolation::kStep : Interpolation::kLinear;
      channels[n].translation = track(mode, times[n], t_values);
      const Interpolation scale_mode = step_node >= 0 && n == step_node + 1 ? Interpolation::kStep : Interpolation::kLinear;
      channels[n].scale = track(scale_mode, times[n], s_values);
    }
    const Clip clip = build_clip("c", std::vector<Transform>(kNodes), channels);
    SamplingContext ctx(kNodes);
    Transform out[kNodes];
    for (float t : {0.0f, 0.2f, 0.5f, 1.0f, 1.3f, 1.9f, 2.5f, 2.95f, 4.0f}) {
      ASSERT_TRUE((SamplingJob{.clip = &clip, .time = t, .context = &ctx, .output = out}).Run());
      for (int n = 0; n < kNodes; ++n) {
        const std::vector<float>& tt = times[n];
        const int c = t < tt[1] ? 0 : 1;
        const double u = std::clamp((double(t) - tt[c]) / (double(tt[c + 1]) - tt[c]), 0.0, 1.0);
        const float* got_t = &out[n].translation.x;
        const float* got_s = &out[n].scale.x;
        // The rest rotation, whole: the blocks' wide stores of the translation
        // and the scale run over into it before it is written.
        EXPECT_EQ(out[n].rotation.x, 0.0f);
        EXPECT_EQ(out[n].rotation.w, 1.0f);
        for (int axis = 0; axis < 3; ++axis) {
          auto lerp = [&](float base) {
            return float(key(n, c, axis, base) * (1 - u) + double(key(n, c + 1, axis, base)) * u);
          };
          const int at_key = t <= tt[0] ? 0 : t >= tt[2] ? 2 : t == tt[1] ? 1 : -1;  // held or on a key: that key
          const int step_key = t >= tt[2] ? 2 : c;                                     // STEP: the key at or before t
          auto expect = [&](const float* got, float base, bool step) {
            SCOPED_TRACE(testing::Message() << "node " << n << " axis " << axis << " t " << t << " step " << step_node);
            if (step) {
              EXPECT_EQ(got[axis], key(n, step_key, axis, base));
            } else if (at_key >= 0) {
              EXPECT_EQ(got[axis], key(n, at_key, axis, base));
            } else {
              EXPECT_NEAR(got[axis], lerp(base), 2e-6f * std::max(1.0f, std::fabs(lerp(base))));
            }
          };
          expect(got_t, -3.0f, n == step_node);
          expect(got_s, 0.5f, step_node >= 0 && n == step_node + 1);
        }
      }
    }
  }
}

// SSE2 and AVX2 sample the same floats (the AVX2 kernels round as the SSE
// ones: no FMA), so a client on one path agrees bit for bit with a server
// on the other: a random rig (LINEAR, STEP and CUBICSPLINE tracks, at least
// 60 nodes) and the demo humanoid (LINEAR only) at times across each clip,
// every float compared.
TEST(SamplingPaths, Sse2AndAvx2GiveTheSameFloats) {
  if (!simd_path_supported(SimdPath::kSse2) || !simd_path_supported(SimdPath::kAvx2)) GTEST_SKIP() << "needs both paths";
  bool linear_only = false, mixed = false;  // both kinds of clip were compared
  for (const RigDocument& doc : {make_random_rig(60, 5), make_demo_humanoid()}) {
    const auto asset = import_gltf_memory(write_glb(doc), "rig.glb");
    ASSERT_TRUE(asset.has_value());
    const SkinAsset& skin = asset->skins[0];
    ASSERT_GE(skin.skeleton.node_count(), 20u);
    for (const Clip& clip : skin.clips) {
      const bool only_linear = (clip.interpolation_mask & ~(1u << unsigned(Interpolation::kLinear))) == 0;
      linear_only |= only_linear;
      mixed |= !only_linear;
      SamplingContext sse_ctx(skin.skeleton.node_count()), avx2_ctx(skin.skeleton.node_count());
      std::vector<Transform> sse(skin.skeleton.node_count()), avx2(skin.skeleton.node_count());
      for (int step = 0; step <= 40; ++step) {
        const float t = clip.duration * float(step) / 37.0f;  // past the end too
        {
          ScopedSimdPath path(SimdPath::kSse2);
          ASSERT_TRUE((SamplingJob{.clip = &clip, .time = t, .context = &sse_ctx, .output = sse}).Run());
        }
        {
          ScopedSimdPath path(SimdPath::kAvx2);
          ASSERT_TRUE((SamplingJob{.clip = &clip, .time = t, .context = &avx2_ctx, .output = avx2}).Run());
        }
        for (std::size_t n = 0; n < sse.size(); ++n)
          for (int f = 0; f < 10; ++f)
            ASSERT_EQ(std::bit_cast<uint32_t>((&sse[n].translation.x)[f]), std::bit_cast<uint32_t>((&avx2[n].translation.x)[f]))
                << clip.name << " t " << t << " node " << n << " float " << f;
      }
    }
  }
  EXPECT_TRUE(linear_only);
  EXPECT_TRUE(mixed);
}
