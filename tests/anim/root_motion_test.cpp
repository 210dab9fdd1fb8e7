// Root motion (anim/root_motion.h) against closed forms: a root moving at a
// constant velocity moves v * dt between any two times, across loop wraps
// and whole loops, forwards and backwards; a constant yaw rate likewise; a
// root walking a circle (forward while turning) moves along the circle's
// chord in its own frame whatever the start time; in-place removal leaves
// the height and the swing; the mixer weights the layers' motions like the
// blend at the root; the demo's walk_forward advances 1.2 m/s.
#include <cmath>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/mixer.h"
#include "anim/rig_document.h"
#include "anim/root_motion.h"

using namespace posecast::anim;

namespace {

// A one-node rig (the root) whose channels are keyed from closed forms at
// `keys` + 1 evenly spaced times over [0, duration].
struct RootPath {
  Vec3 (*position)(double t);
  double (*yaw)(double t);
};

Clip make_root_clip(double duration, int keys, RootPath path) {
  const std::vector<Transform> rest(1);
  std::vector<RawNodeChannels> channels(1);
  for (int k = 0; k <= keys; ++k) {
    const double t = duration * k / keys;
    const Vec3 p = path.position(t);
    const double h = 0.5 * path.yaw(t);
    channels[0].translation.times.push_back(float(t));
    channels[0].translation.values.insert(channels[0].translation.values.end(), {p.x, p.y, p.z});
    channels[0].rotation.times.push_back(float(t));
    channels[0].rotation.values.insert(channels[0].rotation.values.end(), {0, float(std::sin(h)), 0, float(std::cos(h))});
  }
  return build_clip("root", rest, channels);
}

constexpr double kVx = 0.5, kVz = 1.2, kOmega = 0.7, kSpeed = 1.2, kTurn = 0.5;

// Constant velocity (and a constant height, which is not horizontal motion).
const Clip& straight() {
  static const Clip c = make_root_clip(2.0, 1, {[](double t) { return Vec3{float(kVx * t), 0.9f, float(kVz * t)}; },
                                                [](double) { return 0.0; }});
  return c;
}
// Constant yaw rate in place.
const Clip& turning() {
  static const Clip c = make_root_clip(2.0, 1, {[](double) { return Vec3{0, 0.9f, 0}; }, [](double t) { return kOmega * t; }});
  return c;
}
// Forward (its own +Z) at kSpeed while turning at kTurn: a circle of radius
// kSpeed / kTurn. Heading Ry(kTurn t)(0, 0, 1) = (sin, cos), so the position
// is R (1 - cos kTurn t, sin kTurn t). Keys every 5 ms: the chords of linear
// translation keys lie within R (kTurn h)^2 / 8 = 2e-6 m of the arc.
const Clip& circle() {
  static const Clip c = make_root_clip(2.0, 400, {[](double t) {
    const double r = kSpeed / kTurn;
    return Vec3{float(r * (1 - std::cos(kTurn * t))), 0.9f, float(r * std::sin(kTurn * t))};
  }, [](double t) { return kTurn * t; }});
  return c;
}

PlanarMotion run(const Clip& clip, double from, double to, WrapMode wrap = WrapMode::kLoop) {
  PlanarMotion out;
  EXPECT_TRUE((RootMotionJob{.clip = &clip, .root = 0, .from = from, .to = to, .wrap = wrap, .output = &out}.Run()));
  return out;
}

double angle_difference(double a, double b) { return std::fabs(std::remainder(a - b, 2 * 3.14159265358979323846)); }

}  // namespace

TEST(RootMotionJobValidity, EachInputFailsAlone) {
  PlanarMotion out;
  const RootMotionJob ok{.clip = &straight(), .root = 0, .from = 0, .to = 1, .output = &out};
  EXPECT_TRUE(ok.Validate());
  RootMotionJob j = ok;
  j.clip = nullptr;
  EXPECT_FALSE(j.Validate());
  EXPECT_FALSE(j.Run());
  j = ok, j.output = nullptr;
  EXPECT_FALSE(j.Validate());
  j = ok, j.root = -1;
  EXPECT_FALSE(j.Validate());
  j = ok, j.root = 1;  // the clip has one node
  EXPECT_FALSE(j.Validate());
  j = ok, j.from = NAN;
  EXPECT_FALSE(j.Validate());
  j = ok, j.to = INFINITY;
  EXPECT_FALSE(j.Validate());
}

TEST(RootMotion, ConstantVelocityAcrossWrapsAndLoops) {
  // (from, to): inside one loop, across one wrap, across several whole
  // loops, backwards across a wrap, at negative times, ending on a wrap.
  const double cases[][2] = {{0.3, 0.5}, {1.9, 2.1}, {1.5, 7.25}, {2.1, 1.9}, {-3.3, -0.2}, {0.5, 4.0}, {0.0, 2.0}, {10.0, 10.0}};
  for (const auto& c : cases) {
    const double dt = c[1] - c[0];
    const PlanarMotion d = run(straight(), c[0], c[1]);
    EXPECT_NEAR(d.x, kVx * dt, 1e-5) << c[0] << " .. " << c[1];
    EXPECT_NEAR(d.z, kVz * dt, 1e-5) << c[0] << " .. " << c[1];
    EXPECT_NEAR(d.yaw, 0, 1e-6);
  }
}

TEST(RootMotion, IntegratedTicksNeverSnapBack) {
  // 30 Hz for 5 loops: the sum of per-tick deltas is the closed form at
  // every tick and z never decreases.
  PlanarMotion world;
  double prev_z = 0;
  for (int tick = 1; tick <= 300; ++tick) {
    world = compose(world, run(straight(), (tick - 1) / 30.0, tick / 30.0));
    ASSERT_NEAR(world.z, kVz * tick / 30.0, 1e-4) << tick;
    ASSERT_NEAR(world.x, kVx * tick / 30.0, 1e-4) << tick;
    ASSERT_GT(world.z, prev_z);
    prev_z = world.z;
  }
}

TEST(RootMotion, ConstantYawRate) {
  const double cases[][2] = {{0.2, 0.9}, {1.8, 2.3}, {0.5, 6.5}, {3.0, 1.0}};
  for (const auto& c : cases) {
    const PlanarMotion d = run(turning(), c[0], c[1]);
    EXPECT_LT(angle_difference(d.yaw, kOmega * (c[1] - c[0])), 1e-5) << c[0] << " .. " << c[1];
    EXPECT_NEAR(d.x, 0, 1e-6);
    EXPECT_NEAR(d.z, 0, 1e-6);
  }
}

TEST(RootMotion, CircleIsTheSameChordFromAnyStart) {
  // In the frame of the start, a move of dt along the circle is
  // R (1 - cos w dt, sin w dt) turned by w dt, for every start time: also
  // across a wrap and whole loops, which continue the circle.
  const double r = kSpeed / kTurn;
  const double cases[][2] = {{0.1, 0.4}, {1.7, 2.2}, {0.3, 5.1}, {1.99, 2.01}};
  for (const auto& c : cases) {
    const double dt = c[1] - c[0];
    const PlanarMotion d = run(circle(), c[0], c[1]);
    EXPECT_NEAR(d.x, r * (1 - std::cos(kTurn * dt)), 2e-4) << c[0] << " .. " << c[1];
    EXPECT_NEAR(d.z, r * std::sin(kTurn * dt), 2e-4) << c[0] << " .. " << c[1];
    EXPECT_LT(angle_difference(d.yaw, kTurn * dt), 1e-5);
  }
}

TEST(RootMotion, ClampHasNoLoops) {
  // Clamped at [0, 2]: from 1.5 to 7 moves only to the end.
  const PlanarMotion d = run(straight(), 1.5, 7.0, WrapMode::kClamp);
  EXPECT_NEAR(d.z, kVz * 0.5, 1e-5);
  EXPECT_NEAR(run(straight(), -1.0, 0.0, WrapMode::kClamp).z, 0, 1e-9);
}

TEST(RootMotion, PlanarAlgebra) {
  // Ry(pi/2) turns +Z to +X: one metre forward after a quarter turn left is +X.
  const PlanarMotion a{1, 2, 3.14159265358979323846 / 2}, b{0, 1, 0};
  const PlanarMotion ab = compose(a, b);
  EXPECT_NEAR(ab.x, 2, 1e-12);
  EXPECT_NEAR(ab.z, 2, 1e-12);
  const PlanarMotion id = compose(a, inverse(a));
  EXPECT_NEAR(id.x, 0, 1e-12);
  EXPECT_NEAR(id.z, 0, 1e-12);
  EXPECT_NEAR(id.yaw, 0, 1e-12);
  // Four quarter turns with a step each: back at the start (a square).
  const PlanarMotion step{0, 1, 3.14159265358979323846 / 2};
  const PlanarMotion square = power(step, 4);
  EXPECT_NEAR(square.x, 0, 1e-12);
  EXPECT_NEAR(square.z, 0, 1e-12);
  const PlanarMotion back = power(step, -3);  // = step once more
  EXPECT_NEAR(back.x, step.x, 1e-12);
  EXPECT_NEAR(back.z, step.z, 1e-12);
  EXPECT_NEAR(power(PlanarMotion{0, 1.5, 0}, 1000).z, 1500, 1e-9);
  EXPECT_NEAR(wrap_angle(3 * 3.14159265358979323846), 3.14159265358979323846, 1e-12);
  EXPECT_NEAR(wrap_angle(-3.14159265358979323846), 3.14159265358979323846, 1e-12);
}

TEST(RootMotion, InPlaceKeepsHeightAndSwing) {
  // Root = T(1, 0.9, 3) * Ry(0.6) * Rx(0.3): in place it is T(0, 0.9, 0) * Rx(0.3).
  const Quat ry = quat_from_axis_angle({0, 1, 0}, 0.6f), rx = quat_from_axis_angle({1, 0, 0}, 0.3f);
  const Transform root{{1, 0.9f, 3}, multiply(ry, rx), {1, 1, 1}};
  EXPECT_NEAR(yaw_of(root.rotation), 0.6, 1e-6);
  const Transform in_place = make_in_place(root);
  EXPECT_EQ(in_place.translation.x, 0);
  EXPECT_EQ(in_place.translation.z, 0);
  EXPECT_FLOAT_EQ(in_place.translation.y, 0.9f);
  EXPECT_GT(std::fabs(dot(in_place.rotation, rx)), 1 - 1e-6f);
  const PlanarMotion m = planar_frame(root);
  EXPECT_NEAR(m.x, 1, 1e-7);
  EXPECT_NEAR(m.z, 3, 1e-7);
  EXPECT_NEAR(yaw_of(quat_from_axis_angle({0, 1, 0}, -2.5f)), -2.5, 1e-6);
  EXPECT_EQ(yaw_of({1, 0, 0, 0}), 0);  // a half turn about X has no heading
  EXPECT_EQ(parse_root_motion_mode("apply"), RootMotionMode::kApply);
  EXPECT_EQ(parse_root_motion_mode("in_place"), RootMotionMode::kInPlace);
  EXPECT_EQ(parse_root_motion_mode("off"), RootMotionMode::kOff);
  EXPECT_FALSE(parse_root_motion_mode("on"));
  EXPECT_STREQ(to_string(RootMotionMode::kInPlace), "in_place");
}

TEST(RootMotion, MixerWeightsLayersLikeTheBlendAtTheRoot) {
  // Layer a moves (0.5, 1.2) m/s, layer b turns 0.7 rad/s; weights 1 and 3:
  // the motion is (1 a + 3 b) / 4 per component.
  const std::vector<Transform> rest(1);
  Mixer m(1, rest);
  const MixerLayer two[] = {{.clip = &straight(), .weight = 1}, {.clip = &turning(), .weight = 3}};
  ASSERT_TRUE(m.play(two, 0));
  m.advance(0.1);
  PlanarMotion d;
  ASSERT_TRUE(m.root_motion(0, d));
  EXPECT_NEAR(d.x, kVx * 0.1 / 4, 1e-6);
  EXPECT_NEAR(d.z, kVz * 0.1 / 4, 1e-6);
  EXPECT_NEAR(d.yaw, 3 * kOmega * 0.1 / 4, 1e-6);
  EXPECT_FALSE(m.root_motion(1, d));
  // A mask of weight 0 at the root removes b; an additive layer never moves.
  const std::vector<float> off_root = {0};
  const MixerLayer masked[] = {{.clip = &straight()}, {.clip = &turning(), .mask = off_root},
                               {.clip = &turning(), .additive = true}};
  ASSERT_TRUE(m.play(masked, 0));
  m.advance(0.1);
  ASSERT_TRUE(m.root_motion(0, d));
  EXPECT_NEAR(d.z, kVz * 0.1, 1e-6);
  EXPECT_NEAR(d.yaw, 0, 1e-9);
  // One layer at 0.05, under the 0.1 threshold: the rest pose fills half.
  const MixerLayer faint[] = {{.clip = &straight(), .weight = 0.05f}};
  ASSERT_TRUE(m.play(faint, 0));
  m.advance(0.1);
  ASSERT_TRUE(m.root_motion(0, d));
  EXPECT_NEAR(d.z, kVz * 0.1 * 0.5, 1e-6);
  // Paused: no motion; a seek is a jump, not motion.
  m.set_paused(true);
  m.advance(0.1);
  ASSERT_TRUE(m.root_motion(0, d));
  EXPECT_EQ(d.z, 0);
}

TEST(RootMotion, DemoWalkForwardAdvancesAtStrideSpeed) {
  const GltfAsset asset = *import_gltf_memory(write_glb(make_demo_humanoid()), "demo.glb", "");
  const SkinAsset& s = asset.skins[0];
  ASSERT_EQ(s.clips.size(), 3u);
  const int walk_forward = find_clip(asset, "walk_forward");
  ASSERT_EQ(walk_forward, 2);
  const int root = root_motion_node(s.skeleton);
  ASSERT_GE(root, 0);
  EXPECT_EQ(s.skeleton.node_names[std::size_t(root)], "hips");
  // Over three loops at 30 Hz: z is kDemoStrideSpeed * t, x the walk's sway
  // 0.02 sin(2 pi t), the heading the hips' yaw 5 sin(2 pi t) degrees.
  Mixer m(s.skeleton.node_count(), s.skeleton.rest_pose);
  const MixerLayer layer[] = {{.clip = &s.clips[std::size_t(walk_forward)], .clip_index = walk_forward}};
  ASSERT_TRUE(m.play(layer, 0));
  PlanarMotion world;
  for (int tick = 1; tick <= 90; ++tick) {
    m.advance(1.0 / 30);
    PlanarMotion d;
    ASSERT_TRUE(m.root_motion(root, d));
    world = compose(world, d);
    const double t = tick / 30.0, p = 2 * 3.14159265358979323846 * t;
    ASSERT_NEAR(world.z, kDemoStrideSpeed * t, 1e-4) << tick;
    ASSERT_NEAR(world.x, 0.02 * std::sin(p), 1e-4) << tick;
    ASSERT_LT(angle_difference(world.yaw, 5 * 3.14159265358979323846 / 180 * std::sin(p)), 1e-4) << tick;
  }
  // The plain walk stays where it is.
  const MixerLayer walk[] = {{.clip = &s.clips[0]}};
  ASSERT_TRUE(m.play(walk, 0));
  PlanarMotion walked;
  for (int tick = 0; tick < 30; ++tick) {
    m.advance(1.0 / 30);
    PlanarMotion d;
    ASSERT_TRUE(m.root_motion(root, d));
    walked = compose(walked, d);
  }
  EXPECT_NEAR(walked.z, 0, 1e-5);
}
