// The built-in demo humanoid. Y up, +Z forward, metres; the avatar's left is +X.
// Every value is computed from closed forms in double, so the bytes are the
// same on every run and machine with IEEE floats.
#include <cmath>

#include "anim/rig_document.h"

namespace posecast::anim {

namespace {

constexpr double kDeg = 3.14159265358979323846 / 180.0;
constexpr double kTwoPi = 2 * 3.14159265358979323846;

Quat axis_angle(double x, double y, double z, double degrees) {
  const double h = degrees * kDeg * 0.5, s = std::sin(h);
  return {float(x * s), float(y * s), float(z * s), float(std::cos(h))};
}

struct Builder {
  RigDocument doc;

  int node(const char* name, int parent, Vec3 t, bool joint = true) {
    RigNode n;
    n.name = name;
    n.parent = parent;
    n.rest.translation = t;
    n.joint = joint;
    doc.nodes.push_back(n);
    return int(doc.nodes.size() - 1);
  }
  int find(const std::string& name) const {
    for (std::size_t i = 0; i < doc.nodes.size(); ++i)
      if (doc.nodes[i].name == name) return int(i);
    return -1;
  }
};

// A looping channel: `keys` samples of f over [0, duration], the last key a
// copy of the first so the loop seam is exact.
template <typename F>
RigChannel loop_channel(int node, RigPath path, int keys, double duration, F f) {
  RigChannel c;
  c.node = node;
  c.path = path;
  for (int k = 0; k <= keys; ++k) {
    c.times.push_back(float(duration * k / keys));
    const int src = k == keys ? 0 : k;
    const double phase = kTwoPi * src / keys;  // 0 .. 2 pi over the clip
    if (path == RigPath::kRotation) {
      const Quat q = f(phase);
      c.values.insert(c.values.end(), {q.x, q.y, q.z, q.w});
    } else {
      const Quat v = f(phase);  // xyz used
      c.values.insert(c.values.end(), {v.x, v.y, v.z});
    }
  }
  return c;
}

void add_body_mesh(RigDocument& doc) {
  const std::vector<Mat34> world = doc.rest_world();
  const std::vector<int> joints = doc.joint_nodes();
  std::vector<int> joint_index(doc.nodes.size(), -1);
  for (std::size_t j = 0; j < joints.size(); ++j) joint_index[joints[j]] = int(j);
  auto pos = [&](int n) { return Vec3{world[n](0, 3), world[n](1, 3), world[n](2, 3)}; };

  auto add_box = [&](Vec3 a, Vec3 b, float half, int ja, int jb) {
    Vec3 d = b - a;
    d = d * (1.0f / length(d));
    const Vec3 ref = std::fabs(d.y) < 0.9f ? Vec3{0, 1, 0} : Vec3{0, 0, 1};
    Vec3 u = cross(d, ref);
    u = u * (1.0f / length(u));
    const Vec3 v = cross(d, u);
    const auto base = uint16_t(doc.mesh.positions.size());
    for (int end = 0; end < 2; ++end) {
      for (int corner = 0; corner < 4; ++corner) {
        const float su = (corner & 1) ? half : -half, sv = (corner & 2) ? half : -half;
        doc.mesh.positions.push_back((end ? b : a) + u * su + v * sv);
        // The far end blends into the next joint so the body bends smoothly.
        if (end == 0 || jb < 0) {
          doc.mesh.joints.push_back({uint16_t(ja), 0, 0, 0});
          doc.mesh.weights.push_back({1, 0, 0, 0});
        } else {
          doc.mesh.joints.push_back({uint16_t(ja), uint16_t(jb), 0, 0});
          doc.mesh.weights.push_back({0.5f, 0.5f, 0, 0});
        }
      }
    }
    static const uint16_t kFaces[12][3] = {{0, 1, 3}, {0, 3, 2}, {4, 7, 5}, {4, 6, 7}, {0, 4, 5}, {0, 5, 1},
                                           {2, 3, 7}, {2, 7, 6}, {0, 2, 6}, {0, 6, 4}, {1, 5, 7}, {1, 7, 3}};
    for (const auto& f : kFaces)
      for (uint16_t i : f) doc.mesh.indices.push_back(uint16_t(base + i));
  };

  for (std::size_t n = 0; n < doc.nodes.size(); ++n) {
    if (!doc.nodes[n].joint) continue;
    const std::string& name = doc.nodes[n].name;
    int child = -1;
    for (std::size_t c = n + 1; c < doc.nodes.size(); ++c)
      if (doc.nodes[c].parent == int(n) && doc.nodes[c].joint) { child = int(c); break; }
    const float half = name.find("thigh") != std::string::npos || name == "hips" || name.find("chest") == 0 ? 0.09f
                       : name.find("shoulder") != std::string::npos                                      ? 0.05f
                                                                                                          : 0.045f;
    const int ja = joint_index[n];
    if (child >= 0 && name != "hips") {
      add_box(pos(int(n)), pos(child), half, ja, joint_index[child]);
    } else if (name == "head") {
      add_box(pos(int(n)), pos(int(n)) + Vec3{0, 0.22f, 0}, 0.1f, ja, -1);
    } else if (name.find("hand") == 0) {
      const float side = name.back() == 'L' ? 1.0f : -1.0f;
      add_box(pos(int(n)), pos(int(n)) + Vec3{0.12f * side, 0, 0}, 0.04f, ja, -1);
    }
  }
}

}  // namespace

RigDocument make_demo_humanoid() {
  Builder b;
  b.doc.skin_name = "demo_humanoid";
  const int avatar = b.node("Avatar", -1, {0, 0, 0}, false);  // helper root, not a joint
  const int hips = b.node("hips", avatar, {0, 0.95f, 0});
  const int spine = b.node("spine", hips, {0, 0.10f, 0});
  const int chest = b.node("chest", spine, {0, 0.15f, 0});
  const int upper_chest = b.node("chest_upper", chest, {0, 0.15f, 0});
  const int neck = b.node("neck", upper_chest, {0, 0.12f, 0});
  b.node("head", neck, {0, 0.10f, 0});
  for (const char* side : {"L", "R"}) {
    const float sx = side[0] == 'L' ? 1.0f : -1.0f;
    const std::string s = std::string(".") + side;
    const int shoulder = b.node(("shoulder" + s).c_str(), upper_chest, {0.06f * sx, 0.08f, 0});
    const int upper = b.node(("upper_arm" + s).c_str(), shoulder, {0.12f * sx, 0, 0});
    const int fore = b.node(("forearm" + s).c_str(), upper, {0.28f * sx, 0, 0});
    b.node(("hand" + s).c_str(), fore, {0.25f * sx, 0, 0});
  }
  for (const char* side : {"L", "R"}) {
    const float sx = side[0] == 'L' ? 1.0f : -1.0f;
    const std::string s = std::string(".") + side;
    const int thigh = b.node(("thigh" + s).c_str(), hips, {0.1f * sx, -0.05f, 0});
    const int shin = b.node(("shin" + s).c_str(), thigh, {0, -0.42f, 0});
    const int foot = b.node(("foot" + s).c_str(), shin, {0, -0.42f, 0});
    b.node(("toe" + s).c_str(), foot, {0, -0.06f, 0.13f});
  }
  add_body_mesh(b.doc);

  // Walk: 1 s loop, keys at 30 Hz. Phase p in [0, 2 pi); the right side runs half a cycle behind.
  RigAnimation walk{"walk", {}};
  constexpr int kWalkKeys = 30;
  auto rot = [&](int node, auto f) {
    walk.channels.push_back(loop_channel(node, RigPath::kRotation, kWalkKeys, 1.0, f));
  };
  walk.channels.push_back(loop_channel(hips, RigPath::kTranslation, kWalkKeys, 1.0, [](double p) {
    return Quat{float(0.02 * std::sin(p)), float(0.93 + 0.02 * std::cos(2 * p)), 0, 0};
  }));
  rot(hips, [](double p) { return axis_angle(0, 1, 0, 5 * std::sin(p)); });
  rot(spine, [](double p) { return axis_angle(0, 1, 0, -4 * std::sin(p)); });
  rot(b.find("head"), [](double p) { return axis_angle(1, 0, 0, 3 * std::sin(2 * p)); });
  for (int side = 0; side < 2; ++side) {
    const std::string s = side == 0 ? ".L" : ".R";
    const double off = side == 0 ? 0.0 : 3.14159265358979323846;
    const double sx = side == 0 ? 1.0 : -1.0;
    rot(b.find("thigh" + s), [=](double p) { return axis_angle(1, 0, 0, -25 * std::sin(p + off)); });
    rot(b.find("shin" + s), [=](double p) { return axis_angle(1, 0, 0, 5 + 30 * (0.5 + 0.5 * std::sin(p + off - 1.5708))); });
    rot(b.find("foot" + s), [=](double p) { return axis_angle(1, 0, 0, 10 * std::sin(p + off + 0.5)); });
    // Arms hang (75 degrees down from the T pose) and swing against the leg on their side.
    rot(b.find("upper_arm" + s), [=](double p) {
      return multiply(axis_angle(1, 0, 0, 20 * std::sin(p + off)), axis_angle(0, 0, 1, -75 * sx));
    });
    rot(b.find("forearm" + s), [=](double p) { return axis_angle(0, 1, 0, -sx * (15 + 10 * std::sin(p + off))); });
  }
  // Walk forward: the walk with the hips advancing along +Z at kStrideSpeed,
  // for root motion (root_motion.h). Its horizontal travel over one loop is
  // exactly (0, 0, kStrideSpeed): the x sway returns to 0 and z is linear in
  // the key times, so a linear track holds it exactly between keys too.
  // Appended after wave: the clip indices of walk (0) and wave (1) stay.
  RigAnimation walk_forward{"walk_forward", walk.channels};
  for (RigChannel& c : walk_forward.channels) {
    if (c.node != hips || c.path != RigPath::kTranslation) continue;
    for (int k = 0; k <= kWalkKeys; ++k) c.values[std::size_t(k) * 3 + 2] = float(kDemoStrideSpeed * c.times[std::size_t(k)]);
  }
  b.doc.animations.push_back(std::move(walk));

  // Wave: 2 s loop at 20 Hz; the right arm raised and waving, the left arm down.
  RigAnimation wave{"wave", {}};
  constexpr int kWaveKeys = 40;
  auto wrot = [&](int node, auto f) {
    wave.channels.push_back(loop_channel(node, RigPath::kRotation, kWaveKeys, 2.0, f));
  };
  wrot(chest, [](double p) { return axis_angle(1, 0, 0, 2 * std::sin(p)); });
  wrot(b.find("upper_arm.L"), [](double) { return axis_angle(0, 0, 1, -75); });
  wrot(b.find("upper_arm.R"), [](double p) { return axis_angle(0, 0, 1, -60 + 5 * std::sin(p)); });
  wrot(b.find("forearm.R"), [](double p) { return axis_angle(0, 0, 1, -30 - 25 * std::sin(4 * p)); });
  wrot(b.find("head"), [](double p) { return axis_angle(0, 1, 0, -10 + 5 * std::sin(p)); });
  b.doc.animations.push_back(std::move(wave));
  b.doc.animations.push_back(std::move(walk_forward));
  return b.doc;
}

}  // namespace posecast::anim
