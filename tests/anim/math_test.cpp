// Quaternion identities from the paper, Transform <-> matrix against GLM and
// closed forms, and the paper's decomposition (all trace branches).
#include <random>

#include <glm/glm.hpp>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>
#include <gtest/gtest.h>

#include "anim/math.h"

using namespace posecast::anim;

namespace {

void expect_quat_near(Quat a, Quat b, float eps = 1e-6f) {
  EXPECT_NEAR(a.x, b.x, eps);
  EXPECT_NEAR(a.y, b.y, eps);
  EXPECT_NEAR(a.z, b.z, eps);
  EXPECT_NEAR(a.w, b.w, eps);
}

glm::quat to_glm(Quat q) { return glm::quat(q.w, q.x, q.y, q.z); }

Quat random_unit(std::mt19937& rng) {
  std::normal_distribution<float> n;
  return normalize(Quat{n(rng), n(rng), n(rng), n(rng)});
}

}  // namespace

TEST(Quaternion, HamiltonBasisProducts) {
  const Quat i{1, 0, 0, 0}, j{0, 1, 0, 0}, k{0, 0, 1, 0};
  expect_quat_near(multiply(i, j), k);               // ij = k
  expect_quat_near(multiply(j, i), scale(k, -1));    // ji = -k
  expect_quat_near(multiply(j, k), i);               // jk = i
  expect_quat_near(multiply(i, i), Quat{0, 0, 0, -1});  // i^2 = -1
}

TEST(Quaternion, MultiplyMatchesPaperFormulaAndGlm) {
  // (a, u)(b, v) = (ab - u.v, av + bu + u x v), by hand for one pair.
  const Quat p{1, 2, 3, 4}, q{5, 6, 7, 8};
  // ab - u.v = 32 - (5 + 12 + 21) = -6; av + bu + u x v = 4(5,6,7) + 8(1,2,3) + (-4, 8, -4)
  expect_quat_near(multiply(p, q), Quat{20 + 8 - 4, 24 + 16 + 8, 28 + 24 - 4, -6});
  std::mt19937 rng(1);
  for (int n = 0; n < 100; ++n) {
    const Quat a = random_unit(rng), b = random_unit(rng);
    const glm::quat g = to_glm(a) * to_glm(b);
    expect_quat_near(multiply(a, b), Quat{g.x, g.y, g.z, g.w}, 1e-6f);
  }
}

TEST(Quaternion, AddConjugateInverse) {
  expect_quat_near(add(Quat{1, 2, 3, 4}, Quat{0.5f, -2, 1, 1}), Quat{1.5f, 0, 4, 5});
  expect_quat_near(conjugate(Quat{1, 2, 3, 4}), Quat{-1, -2, -3, 4});
  const Quat q{1, 2, 3, 4};  // not unit: inverse = conj / |q|^2 = conj / 30
  expect_quat_near(inverse(q), Quat{-1 / 30.0f, -2 / 30.0f, -3 / 30.0f, 4 / 30.0f});
  expect_quat_near(multiply(q, inverse(q)), Quat{0, 0, 0, 1});
  expect_quat_near(multiply(inverse(q), q), Quat{0, 0, 0, 1});
}

TEST(Quaternion, AxisAngleAndRotate) {
  // 90 degrees about Z: (0, 0, sin 45, cos 45); it maps x to y.
  const Quat q = quat_from_axis_angle({0, 0, 2}, kPi / 2);
  expect_quat_near(q, Quat{0, 0, std::sqrt(0.5f), std::sqrt(0.5f)});
  const Vec3 v = rotate(q, {1, 0, 0});
  EXPECT_NEAR(v.x, 0, 1e-6);
  EXPECT_NEAR(v.y, 1, 1e-6);
  EXPECT_NEAR(v.z, 0, 1e-6);
  // rotate(q, v) = q v q^-1 computed with quaternion products.
  std::mt19937 rng(2);
  for (int n = 0; n < 100; ++n) {
    const Quat r = random_unit(rng);
    const Vec3 p{0.3f, -1.2f, 2.0f};
    const Quat qp = multiply(multiply(r, Quat{p.x, p.y, p.z, 0}), inverse(r));
    const Vec3 rv = rotate(r, p);
    EXPECT_NEAR(rv.x, qp.x, 1e-5);
    EXPECT_NEAR(rv.y, qp.y, 1e-5);
    EXPECT_NEAR(rv.z, qp.z, 1e-5);
  }
}

TEST(Quaternion, SphericalAngles) {
  // lat 0, lon 0: axis (0, 0, 1); lat 90 deg: axis (0, 1, 0); lon 90 deg: axis (1, 0, 0).
  expect_quat_near(quat_from_spherical(0, 0, kPi), Quat{0, 0, 1, 0}, 1e-6f);
  expect_quat_near(quat_from_spherical(kPi / 2, 0, kPi / 3), Quat{0, 0.5f, 0, std::cos(kPi / 6)}, 1e-6f);
  expect_quat_near(quat_from_spherical(0, kPi / 2, kPi / 3), Quat{0.5f, 0, 0, std::cos(kPi / 6)}, 1e-6f);
}

TEST(Quaternion, SlerpMatchesGlmAndTakesShortestArc) {
  std::mt19937 rng(3);
  for (int n = 0; n < 200; ++n) {
    const Quat a = random_unit(rng), b = random_unit(rng);
    const float t = float(n % 11) / 10.0f;
    const glm::quat g = glm::slerp(to_glm(a), to_glm(b), t);  // GLM also takes the short way
    Quat s = slerp(a, b, t);
    EXPECT_LT(angle_between(s, Quat{g.x, g.y, g.z, g.w}), 1e-3f);
  }
  // Halfway between identity and 90 deg about Y is 45 deg about Y, also via -b.
  const Quat b = quat_from_axis_angle({0, 1, 0}, kPi / 2);
  const Quat half = quat_from_axis_angle({0, 1, 0}, kPi / 4);
  EXPECT_LT(angle_between(slerp(Quat{}, b, 0.5f), half), 1e-6f);
  EXPECT_LT(angle_between(slerp(Quat{}, scale(b, -1), 0.5f), half), 1e-6f);
  EXPECT_LT(angle_between(nlerp(Quat{}, scale(b, -1), 0.5f), half), 1e-6f);
}

TEST(Matrix, FromTransformMatchesGlm) {
  std::mt19937 rng(4);
  std::uniform_real_distribution<float> u(-2, 2), s(0.2f, 3);
  for (int n = 0; n < 100; ++n) {
    const Transform t{{u(rng), u(rng), u(rng)}, random_unit(rng), {s(rng), s(rng), s(rng)}};
    const glm::mat4 g = glm::translate(glm::mat4(1), {t.translation.x, t.translation.y, t.translation.z}) *
                        glm::mat4_cast(to_glm(t.rotation)) * glm::scale(glm::mat4(1), {t.scale.x, t.scale.y, t.scale.z});
    float cm[16];
    to_column_major(matrix_from_transform(t), cm);
    for (int i = 0; i < 16; ++i) EXPECT_NEAR(cm[i], glm::value_ptr(g)[i], 1e-5f) << i;
  }
}

TEST(Matrix, MultiplyInverseAndWireLayouts) {
  std::mt19937 rng(5);
  std::uniform_real_distribution<float> u(-2, 2);
  for (int n = 0; n < 50; ++n) {
    const Mat34 a = matrix_from_transform({{u(rng), u(rng), u(rng)}, random_unit(rng), {1.5f, 0.5f, 2}});
    const Mat34 b = matrix_from_transform({{u(rng), u(rng), u(rng)}, random_unit(rng), {0.7f, 1, 1.3f}});
    float ca[16], cb[16], cr[16];
    to_column_major(a, ca);
    to_column_major(b, cb);
    to_column_major(multiply(a, b), cr);
    const glm::mat4 g = glm::make_mat4(ca) * glm::make_mat4(cb);
    for (int i = 0; i < 16; ++i) EXPECT_NEAR(cr[i], glm::value_ptr(g)[i], 1e-4f);
    const Mat34 id = multiply(a, inverse_affine(a));
    for (int r = 0; r < 3; ++r)
      for (int c = 0; c < 4; ++c) EXPECT_NEAR(id(r, c), r == c ? 1 : 0, 1e-5f);
  }
  // 4x3 wire form: x axis, y axis, z axis, translation.
  const Mat34 m = matrix_from_transform({{7, 8, 9}, quat_from_axis_angle({0, 0, 1}, kPi / 2), {1, 1, 1}});
  float w[12];
  to_columns_4x3(m, w);
  const float expect[12] = {0, 1, 0, -1, 0, 0, 0, 0, 1, 7, 8, 9};
  for (int i = 0; i < 12; ++i) EXPECT_NEAR(w[i], expect[i], 1e-6f);
  const Mat34 back = from_columns_4x3(w);
  for (int i = 0; i < 12; ++i) EXPECT_EQ(back.m[i], m.m[i]);
}

TEST(Decompose, RoundTripThousandsOfRandomTransforms) {
  std::mt19937 rng(6);
  std::uniform_real_distribution<float> u(-10, 10), s(0.1f, 4);
  for (int n = 0; n < 5000; ++n) {
    const Transform t{{u(rng), u(rng), u(rng)}, canonical(random_unit(rng)), {s(rng), s(rng), s(rng)}};
    const Transform d = decompose(matrix_from_transform(t));
    EXPECT_NEAR(d.translation.x, t.translation.x, 1e-5f);
    EXPECT_NEAR(d.translation.y, t.translation.y, 1e-5f);
    EXPECT_NEAR(d.translation.z, t.translation.z, 1e-5f);
    EXPECT_NEAR(d.scale.x, t.scale.x, 1e-5f * std::max(1.0f, t.scale.x));
    EXPECT_NEAR(d.scale.y, t.scale.y, 1e-5f * std::max(1.0f, t.scale.y));
    EXPECT_NEAR(d.scale.z, t.scale.z, 1e-5f * std::max(1.0f, t.scale.z));
    // q and -q are equal; canonical() makes w >= 0 on both sides, so compare the angle.
    EXPECT_LT(angle_between(d.rotation, t.rotation), 2e-5f);
    EXPECT_GE(d.rotation.w, 0);
  }
}

TEST(Decompose, TraceBranchesOnHalfTurns) {
  // 180 degrees about x, y, z and about (1,1,0)/sqrt2: trace = -1, each branch in turn.
  const struct { Vec3 axis; Quat expected; } cases[] = {
      {{1, 0, 0}, {1, 0, 0, 0}},
      {{0, 1, 0}, {0, 1, 0, 0}},
      {{0, 0, 1}, {0, 0, 1, 0}},
      {{1, 1, 0}, {std::sqrt(0.5f), std::sqrt(0.5f), 0, 0}},
  };
  for (const auto& c : cases) {
    const Mat34 m = matrix_from_transform({{1, 2, 3}, quat_from_axis_angle(c.axis, kPi), {2, 2, 2}});
    const Transform d = decompose(m);
    EXPECT_LT(angle_between(d.rotation, c.expected), 1e-5f);
    EXPECT_NEAR(d.scale.x, 2, 1e-5f);
  }
  // A hand-written matrix: rotation of 180 degrees about z has diag (-1, -1, 1).
  Mat34 m;
  m(0, 0) = -1;
  m(1, 1) = -1;
  const Transform d = decompose(m);
  EXPECT_LT(angle_between(d.rotation, Quat{0, 0, 1, 0}), 1e-6f);
}

TEST(Decompose, NegativeDeterminantNegatesXScale) {
  const Transform t{{0, 1, 0}, quat_from_axis_angle({0, 1, 0}, 0.7f), {-2, 3, 4}};
  const Mat34 m = matrix_from_transform(t);
  ASSERT_LT(determinant3(m), 0);
  const Transform d = decompose(m);
  EXPECT_NEAR(d.scale.x, -2, 1e-5f);
  EXPECT_NEAR(d.scale.y, 3, 1e-5f);
  EXPECT_NEAR(d.scale.z, 4, 1e-5f);
  EXPECT_LT(angle_between(d.rotation, t.rotation), 1e-5f);
  // Recomposing reproduces the mirrored matrix.
  const Mat34 r = matrix_from_transform(d);
  for (int i = 0; i < 12; ++i) EXPECT_NEAR(r.m[i], m.m[i], 1e-5f);
}
