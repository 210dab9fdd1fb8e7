// Random rigs for tests: deterministic for a seed (own generator and float
// mapping, not std distributions, whose output differs between libraries).
#include <algorithm>
#include <cmath>

#include "anim/rig_document.h"

namespace posecast::anim {

namespace {

class Rng {
 public:
  explicit Rng(uint64_t seed) : s_(seed * 0x9E3779B97F4A7C15ull + 1) {}
  uint64_t next() {  // splitmix64
    uint64_t z = (s_ += 0x9E3779B97F4A7C15ull);
    z = (z ^ (z >> 30)) * 0xBF58476D1CE4E5B9ull;
    z = (z ^ (z >> 27)) * 0x94D049BB133111EBull;
    return z ^ (z >> 31);
  }
  float uniform(float lo, float hi) { return lo + (hi - lo) * float(next() >> 40) * (1.0f / 16777216.0f); }
  int below(int n) { return int(next() % uint64_t(n)); }

 private:
  uint64_t s_;
};

Quat random_rotation(Rng& r) {
  Quat q{r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-1, 1)};
  const float len = length(q);
  return len < 1e-3f ? Quat{} : normalize(q);
}

std::vector<float> key_times(Rng& r, int keys) {
  std::vector<float> t;
  float now = r.below(3) == 0 ? r.uniform(0.0f, 0.3f) : 0.0f;  // some tracks start late
  for (int k = 0; k < keys; ++k) {
    t.push_back(now);
    now += r.uniform(0.05f, 0.5f);
  }
  return t;
}

RigChannel random_channel(Rng& r, int node, RigPath path, int max_keys) {
  RigChannel c;
  c.node = node;
  c.path = path;
  const int kind = r.below(3);
  c.interpolation = kind == 0 ? Interpolation::kLinear : kind == 1 ? Interpolation::kStep : Interpolation::kCubicSpline;
  const bool cubic = c.interpolation == Interpolation::kCubicSpline;
  const int keys = cubic ? 2 + r.below(std::max(max_keys - 1, 1)) : 1 + r.below(max_keys);  // glTF: cubic needs 2
  c.times = key_times(r, keys);
  for (int k = 0; k < keys; ++k) {
    for (int e = 0; e < (cubic ? 3 : 1); ++e) {
      const bool tangent = cubic && e != 1;
      if (path == RigPath::kRotation) {
        const Quat q = tangent ? Quat{r.uniform(-0.5f, 0.5f), r.uniform(-0.5f, 0.5f), r.uniform(-0.5f, 0.5f),
                                      r.uniform(-0.5f, 0.5f)}
                               : random_rotation(r);
        c.values.insert(c.values.end(), {q.x, q.y, q.z, q.w});
      } else if (path == RigPath::kScale) {
        const float lo = tangent ? -0.5f : 0.5f, hi = tangent ? 0.5f : 1.5f;
        c.values.insert(c.values.end(), {r.uniform(lo, hi), r.uniform(lo, hi), r.uniform(lo, hi)});
      } else {
        c.values.insert(c.values.end(), {r.uniform(-1, 1), r.uniform(-1, 1), r.uniform(-1, 1)});
      }
    }
  }
  return c;
}

}  // namespace

RigDocument make_random_rig(int joints, uint64_t seed) {
  Rng r(seed);
  RigDocument doc;
  doc.skin_name = "random_rig";
  joints = std::max(joints, 1);
  doc.nodes.push_back({"rig_root", -1, {}, false});  // animated helper above the skin
  doc.nodes[0].rest.translation = {r.uniform(-1, 1), 0, r.uniform(-1, 1)};
  std::vector<int> joint_nodes;
  for (int j = 0; j < joints; ++j) {
    int parent = joint_nodes.empty() ? 0 : joint_nodes[r.below(int(joint_nodes.size()))];
    if (j == joints / 2 && j > 0) {  // a helper between two joints
      doc.nodes.push_back({"helper_mid", parent, {}, false});
      doc.nodes.back().rest.translation = {r.uniform(-0.3f, 0.3f), r.uniform(0, 0.3f), 0};
      doc.nodes.back().rest.rotation = random_rotation(r);
      parent = int(doc.nodes.size() - 1);
    }
    RigNode n;
    n.name = "joint_" + std::to_string(j);
    n.parent = parent;
    n.rest.translation = {r.uniform(-0.5f, 0.5f), r.uniform(0.05f, 0.5f), r.uniform(-0.5f, 0.5f)};
    n.rest.rotation = random_rotation(r);
    if (r.below(2)) n.rest.scale = {r.uniform(0.6f, 1.4f), r.uniform(0.6f, 1.4f), r.uniform(0.6f, 1.4f)};
    doc.nodes.push_back(n);
    joint_nodes.push_back(int(doc.nodes.size() - 1));
  }
  RigAnimation a{"random_a", {}};
  for (RigPath p : {RigPath::kTranslation, RigPath::kRotation}) a.channels.push_back(random_channel(r, 0, p, 6));
  for (std::size_t n = 1; n < doc.nodes.size(); ++n)
    for (RigPath p : {RigPath::kTranslation, RigPath::kRotation, RigPath::kScale})
      if (r.below(4) != 0) a.channels.push_back(random_channel(r, int(n), p, 8));
  doc.animations.push_back(std::move(a));
  // A second clip of single-key channels and short cubic ones: the degenerate cases.
  RigAnimation b{"random_b", {}};
  for (std::size_t n = 0; n < doc.nodes.size(); n += 2)
    b.channels.push_back(random_channel(r, int(n), RigPath::kRotation, 1));
  doc.animations.push_back(std::move(b));
  return doc;
}

}  // namespace posecast::anim
