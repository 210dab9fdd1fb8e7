// LocalToModelJob and PaletteJob against GLM (parent * T * R * S, world * inverse
// bind), and the SSE palette against the scalar reference path.
#include <random>

#include <glm/glm.hpp>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <gtest/gtest.h>

#include "anim/local_to_model.h"
#include "anim/palette.h"
#include "anim/simd.h"
#include "anim/simd_path.h"
#include "tests/support/simd_paths.h"

using namespace posecast::anim;

namespace {

struct RandomHierarchy {
  std::vector<int16_t> parents;
  std::vector<Transform> locals;
  std::vector<glm::mat4> glm_locals;

  explicit RandomHierarchy(int n, uint32_t seed) {
    std::mt19937 rng(seed);
    std::uniform_real_distribution<float> u(-1, 1), s(0.5f, 1.5f);
    for (int i = 0; i < n; ++i) {
      parents.push_back(int16_t(i == 0 ? -1 : std::uniform_int_distribution<int>(-1, i - 1)(rng)));
      const Quat q = normalize(Quat{u(rng), u(rng), u(rng), u(rng)});
      const Transform t{{u(rng), u(rng), u(rng)}, q, {s(rng), s(rng), s(rng)}};  // non-uniform: shear in models
      locals.push_back(t);
      glm_locals.push_back(glm::translate(glm::mat4(1), {t.translation.x, t.translation.y, t.translation.z}) *
                           glm::mat4_cast(glm::quat(q.w, q.x, q.y, q.z)) *
                           glm::scale(glm::mat4(1), {t.scale.x, t.scale.y, t.scale.z}));
    }
  }
};

void expect_matrix_near(const Mat34& m, const glm::mat4& g, float eps) {
  float cm[16];
  to_column_major(m, cm);
  for (int i = 0; i < 16; ++i) EXPECT_NEAR(cm[i], glm::value_ptr(g)[i], eps * std::max(1.0f, std::fabs(cm[i]))) << i;
}

}  // namespace

TEST(LocalToModelJobValidity, EachInputFailsAlone) {
  RandomHierarchy h(4, 1);
  std::vector<Mat34> models(4), small(3);
  EXPECT_TRUE((LocalToModelJob{.parents = h.parents, .locals = h.locals, .models = models}).Run());
  EXPECT_FALSE((LocalToModelJob{.parents = h.parents, .locals = {h.locals.data(), 3}, .models = models}).Run());
  EXPECT_FALSE((LocalToModelJob{.parents = h.parents, .locals = h.locals, .models = small}).Run());
  std::vector<int16_t> child_first = {1, -1, 0, 0};  // violates parents-before-children
  EXPECT_FALSE((LocalToModelJob{.parents = child_first, .locals = h.locals, .models = models}).Run());
}

TEST(LocalToModel, MatchesGlmParentTimesLocal) {
  RandomHierarchy h(64, 2);
  std::vector<Mat34> models(64);
  const Mat34 root = matrix_from_transform({{0, 0, 5}, quat_from_axis_angle({0, 1, 0}, 1.0f), {2, 2, 2}});
  ASSERT_TRUE((LocalToModelJob{.parents = h.parents, .locals = h.locals, .models = models, .root = &root}).Run());
  float rc[16];
  to_column_major(root, rc);
  std::vector<glm::mat4> ref(64);
  for (int i = 0; i < 64; ++i) {
    const glm::mat4 parent = h.parents[i] < 0 ? glm::make_mat4(rc) : ref[h.parents[i]];
    ref[i] = parent * h.glm_locals[i];
    expect_matrix_near(models[i], ref[i], 1e-4f);
  }
}

TEST(PaletteJobValidity, EachInputFailsAlone) {
  std::vector<Mat34> models(3), binds(2), palette(2), small(1);
  std::vector<int32_t> joints = {2, 0}, bad = {3, 0};
  EXPECT_TRUE((PaletteJob{.models = models, .joint_nodes = joints, .inverse_binds = binds, .palette = palette}).Run());
  EXPECT_FALSE((PaletteJob{.models = models, .joint_nodes = bad, .inverse_binds = binds, .palette = palette}).Run());
  EXPECT_FALSE((PaletteJob{.models = models, .joint_nodes = joints, .inverse_binds = small, .palette = palette}).Run());
  EXPECT_FALSE((PaletteJob{.models = models, .joint_nodes = joints, .inverse_binds = binds, .palette = small}).Run());
}

// Run() on every SIMD path against RunReference() and GLM.
class PalettePath : public testing::TestWithParam<SimdPath> {};

// 256 joints, and 255 and 1 (the AVX2 path bakes two joints at a time: an
// odd count leaves one alone).
TEST_P(PalettePath, MatchesScalarAndGlm) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  RandomHierarchy h(256, 3), binds_src(256, 4);
  std::vector<Mat34> models(256), all_binds(256);
  ASSERT_TRUE((LocalToModelJob{.parents = h.parents, .locals = h.locals, .models = models}).Run());
  std::vector<int32_t> all_joints(256);
  for (int j = 0; j < 256; ++j) {
    all_joints[j] = (j * 37) % 256;
    all_binds[j] = inverse_affine(matrix_from_transform(binds_src.locals[j]));
  }
  for (const std::size_t count : {256u, 255u, 1u}) {
    SCOPED_TRACE(count);
    const std::span<const int32_t> joints(all_joints.data(), count);
    const std::span<const Mat34> binds(all_binds.data(), count);
    std::vector<Mat34> got(count + 1), ref(count);  // one spare: nothing past the joints is written
    const Mat34 sentinel = matrix_from_transform({{9, 9, 9}, {}, {9, 9, 9}});
    got.back() = sentinel;
    const PaletteJob job{.models = models, .joint_nodes = joints, .inverse_binds = binds, .palette = got};
    ASSERT_TRUE(job.Run());
    ASSERT_TRUE((PaletteJob{.models = models, .joint_nodes = joints, .inverse_binds = binds, .palette = ref}).RunReference());
    for (int k = 0; k < 12; ++k) EXPECT_EQ(got.back().m[k], sentinel.m[k]);
    for (std::size_t j = 0; j < count; ++j) {
      for (int i = 0; i < 12; ++i)
        EXPECT_NEAR(got[j].m[i], ref[j].m[i], 1e-6f * std::max(1.0f, std::fabs(ref[j].m[i])));
      float mc[16], bc[16];
      to_column_major(models[joints[j]], mc);
      to_column_major(binds[j], bc);
      expect_matrix_near(got[j], glm::make_mat4(mc) * glm::make_mat4(bc), 1e-4f);
    }
  }
}

TEST(Simd, SseAndReferenceKernelsAgree) {
  // Both kernels are compiled on x86; the jobs use simd::multiply (SSE unless POSECAST_SIMD_REF).
  RandomHierarchy h(32, 5);
  for (int i = 0; i + 1 < 32; ++i) {
    const Mat34 a = matrix_from_transform(h.locals[i]), b = matrix_from_transform(h.locals[i + 1]);
    Mat34 r, s;
    simd::ref::multiply(a, b, r);
    simd::multiply(a, b, s);
    const Mat34 m = multiply(a, b);
    for (int k = 0; k < 12; ++k) {
      EXPECT_NEAR(r.m[k], m.m[k], 1e-6f * std::max(1.0f, std::fabs(m.m[k])));
      EXPECT_NEAR(s.m[k], m.m[k], 1e-6f * std::max(1.0f, std::fabs(m.m[k])));
    }
  }
#if defined(POSECAST_SIMD_REF)
  EXPECT_FALSE(simd::kUsesSse);  // ./dev test's build-simdref stage really runs the jobs on ref::
#elif defined(POSECAST_HAVE_SSE)
  EXPECT_TRUE(simd::kUsesSse);
#endif
}

// Every SIMD path of LocalToModelJob against GLM, at sizes that leave every
// tail length of the 4- and 8-joint blocks, with and without a root, on
// random parents, a chain and a fan.
class LocalToModelPath : public testing::TestWithParam<SimdPath> {};

TEST_P(LocalToModelPath, MatchesGlmAtEveryBlockTail) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  const Mat34 root = matrix_from_transform({{1, -2, 3}, quat_from_axis_angle({1, 0, 0}, 0.7f), {1.5f, 0.5f, 1}});
  float rc[16];
  to_column_major(root, rc);
  enum class Shape { kRandom, kChain, kFan };
  for (const Shape shape : {Shape::kRandom, Shape::kChain, Shape::kFan}) {
    for (int n : {1, 3, 4, 5, 7, 8, 9, 15, 16, 17, 23, 64, 70}) {
      RandomHierarchy h(n, uint32_t(100 + n));
      for (int i = 0; i < n && shape != Shape::kRandom; ++i) h.parents[i] = int16_t(shape == Shape::kChain ? i - 1 : i == 0 ? -1 : 0);
      for (const Mat34* r : {static_cast<const Mat34*>(nullptr), &root}) {
        SCOPED_TRACE(testing::Message() << "shape " << int(shape) << ", " << n << " joints");
        std::vector<Mat34> models(std::size_t(n) + 1);  // one spare: nothing past parents.size() is written
        const Mat34 sentinel = matrix_from_transform({{9, 9, 9}, {}, {9, 9, 9}});
        models.back() = sentinel;
        ASSERT_TRUE((LocalToModelJob{.parents = h.parents, .locals = h.locals, .models = models, .root = r}).Run());
        std::vector<glm::mat4> ref(static_cast<std::size_t>(n));
        for (int i = 0; i < n; ++i) {
          const glm::mat4 parent = h.parents[i] >= 0 ? ref[h.parents[i]] : r ? glm::make_mat4(rc) : glm::mat4(1);
          ref[i] = parent * h.glm_locals[i];
          expect_matrix_near(models[i], ref[i], 1e-4f);
        }
        for (int k = 0; k < 12; ++k) EXPECT_EQ(models.back().m[k], sentinel.m[k]);
      }
    }
  }
}

// The AVX2 path takes a block of eight, i..i+7, as four pairs (i + k,
// i + 4 + k), k = 0..3, and puts off a high joint whose parent is not
// computed by its pair's turn. Every parent joint 12 + k of the block 8..15
// can have, each alone, with the other high joints below joint 0 (ready) or
// each below the joint before it (a chain: put off when the one before is),
// against GLM. The models start at zero, so a parent read before it is
// computed shows.
TEST_P(LocalToModelPath, MatchesGlmForEveryParentOfABlocksHighHalf) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  RandomHierarchy h(16, 11);
  for (const bool chain : {false, true}) {
    for (int k = 0; k < 4; ++k) {
      for (int p = -1; p < 12 + k; ++p) {
        std::vector<int16_t> parents = h.parents;
        for (int j = 12; j < 16; ++j) parents[j] = int16_t(chain ? j - 1 : 0);
        parents[12 + k] = int16_t(p);
        std::vector<Mat34> models(16);
        ASSERT_TRUE((LocalToModelJob{.parents = parents, .locals = h.locals, .models = models}).Run());
        std::vector<glm::mat4> ref(16);
        for (int i = 0; i < 16; ++i) {
          ref[i] = (parents[i] >= 0 ? ref[parents[i]] : glm::mat4(1)) * h.glm_locals[i];
          SCOPED_TRACE(testing::Message() << (chain ? "chain, " : "") << "joint " << 12 + k << " below " << p
                                          << ", joint " << i);
          expect_matrix_near(models[i], ref[i], 1e-4f);
        }
      }
    }
  }
}

// Every joint of 8, 16 and 19 (full blocks, and a tail) given a parent that
// does not precede it: itself, the joint after it, the last joint, one past
// the end and far past it. Under ASan this also shows that none is read.
TEST_P(LocalToModelPath, RefusesAChildBeforeItsParentInEveryBlockPosition) {
  POSECAST_FORCE_SIMD_PATH_OR_SKIP();
  for (const int n : {8, 16, 19}) {
    RandomHierarchy h(n, 7);
    std::vector<Mat34> models(static_cast<std::size_t>(n));
    for (int i = 0; i < n; ++i) {
      for (const int bad : {i, i + 1, n - 1, n, 1000, 32767}) {
        std::vector<int16_t> parents = h.parents;
        parents[i] = int16_t(bad);
        EXPECT_FALSE((LocalToModelJob{.parents = parents, .locals = h.locals, .models = models}).Run())
            << n << " joints, joint " << i << " below " << bad;
      }
    }
  }
}

INSTANTIATE_TEST_SUITE_P(Simd, PalettePath, testing::ValuesIn(posecast::test::kAllSimdPaths),
                         posecast::test::simd_path_name);
INSTANTIATE_TEST_SUITE_P(Simd, LocalToModelPath, testing::ValuesIn(posecast::test::kAllSimdPaths),
                         posecast::test::simd_path_name);

TEST(SimdPath, ChoiceFollowsTheCpuAndCanBeForced) {
  EXPECT_EQ(parse_simd_path("sse2"), SimdPath::kSse2);
  EXPECT_EQ(parse_simd_path("avx2"), SimdPath::kAvx2);
  EXPECT_EQ(parse_simd_path("auto"), best_simd_path());
  EXPECT_FALSE(parse_simd_path("avx512").has_value());
#if defined(POSECAST_SIMD_REF)
  EXPECT_EQ(simd_path(), SimdPath::kReference);
  EXPECT_FALSE(set_simd_path(SimdPath::kSse2));
  EXPECT_FALSE(set_simd_path(SimdPath::kAvx2));
#else
  const bool has_avx2 = __builtin_cpu_supports("avx2") && __builtin_cpu_supports("fma");
  EXPECT_EQ(simd_path_supported(SimdPath::kAvx2), has_avx2);
  EXPECT_EQ(best_simd_path(), has_avx2 ? SimdPath::kAvx2 : SimdPath::kSse2);
  EXPECT_FALSE(set_simd_path(SimdPath::kReference));  // compiled out of the SIMD build's jobs
  posecast::anim::ScopedSimdPath sse(SimdPath::kSse2);
  EXPECT_TRUE(sse.ok());
  EXPECT_EQ(simd_path(), SimdPath::kSse2);
#endif
}
