#pragma once
// Benchmark rigs and the naive baseline shared by the benchmark binaries.
//
// The rig: N joints in a random hierarchy, every joint animated in T, R and S
// (LINEAR, keys at 30 Hz over 2 s), round-tripped through .glb and the real
// importer so the benchmark measures the Clip the server plays.
//
// The naive baseline (issue 2): per joint and per T/R/S track, std::upper_bound
// over the key times, glm::mix / glm::slerp, then
// glm::translate * glm::mat4_cast * glm::scale, times the parent's model
// matrix, times the inverse bind.
#include <algorithm>
#include <cmath>
#include <vector>

#include <glm/glm.hpp>
#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/gtc/type_ptr.hpp>

#include "anim/gltf_import.h"
#include "anim/rig_document.h"

namespace posecast::bench {

// shared_times: every track keyed at the same instants (as exporters usually
// write, one input accessor for many channels); false: each track's keys are
// offset by its own fraction of a frame, so no two tracks share key times.
inline anim::RigDocument make_bench_rig(int joints, uint64_t seed = 42, bool shared_times = true) {
  anim::RigDocument doc = anim::make_random_rig(joints, seed);
  doc.animations.clear();
  anim::RigAnimation a{"bench", {}};
  constexpr int kKeys = 61;
  for (std::size_t n = 0; n < doc.nodes.size(); ++n) {
    if (!doc.nodes[n].joint) continue;
    const anim::Transform r = doc.nodes[n].rest;
    for (auto path : {anim::RigPath::kTranslation, anim::RigPath::kRotation, anim::RigPath::kScale}) {
      anim::RigChannel c;
      c.node = int(n);
      c.path = path;
      const float offset = shared_times ? 0.0f : float((n * 3 + int(path)) % 31) / (31.0f * 30.0f);
      for (int k = 0; k < kKeys; ++k) {
        const float t = k / 30.0f + (k > 0 ? offset : 0.0f), ph = float(n) * 0.37f + t * 3.0f;
        c.times.push_back(t);
        if (path == anim::RigPath::kRotation) {
          const anim::Quat q = anim::multiply(anim::quat_from_axis_angle({std::sin(ph), 1, std::cos(ph)}, 0.6f * std::sin(ph)), r.rotation);
          c.values.insert(c.values.end(), {q.x, q.y, q.z, q.w});
        } else if (path == anim::RigPath::kTranslation) {
          c.values.insert(c.values.end(), {r.translation.x + 0.05f * std::sin(ph), r.translation.y, r.translation.z});
        } else {
          c.values.insert(c.values.end(), {r.scale.x, r.scale.y * (1 + 0.1f * std::sin(ph)), r.scale.z});
        }
      }
      a.channels.push_back(std::move(c));
    }
  }
  doc.animations.push_back(std::move(a));
  return doc;
}

inline anim::SkinAsset import_rig(const anim::RigDocument& doc) {
  const std::vector<uint8_t> glb = anim::write_glb(doc);
  auto asset = anim::import_gltf_memory(glb, "bench.glb");
  return std::move(asset->skins[0]);
}

// The naive baseline's data: per node, raw key arrays in GLM types.
struct NaiveRig {
  struct Vec3Track { std::vector<float> times; std::vector<glm::vec3> values; };
  struct QuatTrack { std::vector<float> times; std::vector<glm::quat> values; };
  std::vector<int> parents;
  std::vector<Vec3Track> t, s;
  std::vector<QuatTrack> r;
  std::vector<int> joint_nodes;
  std::vector<glm::mat4> inverse_binds;

  explicit NaiveRig(const anim::RigDocument& doc) {
    const std::size_t n = doc.nodes.size();
    parents.resize(n);
    t.resize(n);
    s.resize(n);
    r.resize(n);
    for (std::size_t i = 0; i < n; ++i) {
      parents[i] = doc.nodes[i].parent;
      const anim::Transform& rest = doc.nodes[i].rest;
      t[i] = {{0}, {glm::vec3(rest.translation.x, rest.translation.y, rest.translation.z)}};
      s[i] = {{0}, {glm::vec3(rest.scale.x, rest.scale.y, rest.scale.z)}};
      r[i] = {{0}, {glm::quat(rest.rotation.w, rest.rotation.x, rest.rotation.y, rest.rotation.z)}};
    }
    for (const auto& c : doc.animations[0].channels) {
      const float* v = c.values.data();
      if (c.path == anim::RigPath::kRotation) {
        r[c.node].times = c.times;
        r[c.node].values.clear();
        for (std::size_t k = 0; k < c.times.size(); ++k) r[c.node].values.emplace_back(v[4 * k + 3], v[4 * k], v[4 * k + 1], v[4 * k + 2]);
      } else {
        auto& tr = c.path == anim::RigPath::kTranslation ? t[c.node] : s[c.node];
        tr.times = c.times;
        tr.values.clear();
        for (std::size_t k = 0; k < c.times.size(); ++k) tr.values.emplace_back(v[3 * k], v[3 * k + 1], v[3 * k + 2]);
      }
    }
    const std::vector<anim::Mat34> world = doc.rest_world();
    joint_nodes = doc.joint_nodes();
    for (int j : joint_nodes) {
      float cm[16];
      anim::to_column_major(anim::inverse_affine(world[j]), cm);
      inverse_binds.push_back(glm::make_mat4(cm));
    }
  }

  template <typename Track>
  static auto sample(const Track& tr, float time) {
    const auto it = std::upper_bound(tr.times.begin(), tr.times.end(), time);
    if (it == tr.times.begin()) return tr.values.front();
    if (it == tr.times.end()) return tr.values.back();
    const std::size_t k = std::size_t(it - tr.times.begin());
    const float u = (time - tr.times[k - 1]) / (tr.times[k] - tr.times[k - 1]);
    if constexpr (std::is_same_v<Track, QuatTrack>) {
      return glm::slerp(tr.values[k - 1], tr.values[k], u);
    } else {
      return glm::mix(tr.values[k - 1], tr.values[k], u);
    }
  }

  // models: per node, palette: per joint.
  void update(float time, std::vector<glm::mat4>& models, std::vector<glm::mat4>& palette) const {
    for (std::size_t i = 0; i < parents.size(); ++i) {
      const glm::mat4 local = glm::translate(glm::mat4(1), sample(t[i], time)) * glm::mat4_cast(sample(r[i], time)) *
                              glm::scale(glm::mat4(1), sample(s[i], time));
      models[i] = parents[i] < 0 ? local : models[parents[i]] * local;
    }
    for (std::size_t j = 0; j < joint_nodes.size(); ++j) palette[j] = models[joint_nodes[j]] * inverse_binds[j];
  }
};

}  // namespace posecast::bench
