#include <algorithm>
#include <cmath>
#include <map>

#include "anim/clip.h"

namespace posecast::anim {

const char* to_string(Interpolation i) {
  switch (i) {
    case Interpolation::kLinear: return "LINEAR";
    case Interpolation::kStep: return "STEP";
    case Interpolation::kCubicSpline: return "CUBICSPLINE";
  }
  return "?";
}

namespace {

// Key k of a raw track (a single key stands for two).
std::size_t src_key(const RawTrack& raw, std::size_t k) { return std::min(k, raw.times.size() - 1); }

struct Packer {
  Clip& clip;
  std::map<std::vector<float>, uint32_t> time_index;  // dedup of identical time arrays

  // The time track of a raw track's key times (padded to two keys), shared
  // with every other track that has the same times.
  uint32_t time_track(const RawTrack& raw) {
    std::vector<float> t(std::max<std::size_t>(raw.times.size(), 2));
    for (std::size_t k = 0; k < t.size(); ++k) t[k] = raw.times[src_key(raw, k)];
    auto [it, fresh] = time_index.emplace(t, uint32_t(clip.time_tracks.size()));
    if (!fresh) return it->second;
    clip.time_tracks.push_back({uint32_t(clip.times.size()), uint32_t(t.size())});
    for (std::size_t k = 0; k < t.size(); ++k) {
      const double dt = k + 1 < t.size() ? double(t[k + 1]) - t[k] : 0.0;
      clip.times.push_back(t[k]);
      clip.inv_dt.push_back(dt > 0 ? float(1.0 / dt) : 0.0f);
    }
    return it->second;
  }

  // The fields every track kind sets the same way; `raw` is the channel, or a
  // one-key constant made from the rest value when there is none.
  Track begin_track(const RawTrack& given, const RawTrack& raw, std::size_t values, std::size_t tangents) {
    Track tr;
    tr.animated = !given.times.empty();
    tr.interpolation = raw.interpolation;
    tr.time_track = time_track(raw);
    tr.first_value = uint32_t(values);
    tr.first_tangent = uint32_t(tangents);
    if (tr.animated) clip.interpolation_mask |= uint8_t(1u << unsigned(raw.interpolation));
    return tr;
  }

  Track vec_track(const RawTrack& given, Vec3 rest) {
    const RawTrack constant{Interpolation::kLinear, {0.0f}, {rest.x, rest.y, rest.z}};
    const RawTrack& raw = given.times.empty() ? constant : given;
    const Track tr = begin_track(given, raw, clip.vec_values.size(), clip.vec_tangents.size());
    const bool cubic = raw.interpolation == Interpolation::kCubicSpline;
    const std::size_t per_key = cubic ? 3 : 1;
    auto vec_at = [&](std::size_t key, std::size_t element) {
      const float* v = &raw.values[(src_key(raw, key) * per_key + element) * 3];
      return Vec3{v[0], v[1], v[2]};
    };
    for (std::size_t k = 0; k < clip.time_tracks[tr.time_track].key_count; ++k) {
      clip.vec_values.push_back(vec_at(k, cubic ? 1 : 0));
      if (cubic) clip.vec_tangents.push_back({vec_at(k, 0), vec_at(k, 2)});
    }
    return tr;
  }

  Track quat_track(const RawTrack& given, Quat rest) {
    const RawTrack constant{Interpolation::kLinear, {0.0f}, {rest.x, rest.y, rest.z, rest.w}};
    const RawTrack& raw = given.times.empty() ? constant : given;
    const Track tr = begin_track(given, raw, clip.quat_keys.size(), clip.quat_tangents.size());
    const uint32_t n = clip.time_tracks[tr.time_track].key_count;
    const bool cubic = raw.interpolation == Interpolation::kCubicSpline;
    const std::size_t per_key = cubic ? 3 : 1;
    auto quat_at = [&](std::size_t key, std::size_t element) {
      const float* v = &raw.values[(src_key(raw, key) * per_key + element) * 4];
      return Quat{v[0], v[1], v[2], v[3]};
    };
    for (std::size_t k = 0; k < n; ++k) {
      Quat q = quat_at(k, cubic ? 1 : 0);
      // Cubic values and tangents are used as given (the spline is linear in
      // them); linear/step keys are unit and on the predecessor's hemisphere.
      if (!cubic) {
        q = normalize(q);
        if (k > 0 && dot(clip.quat_keys.back().value, q) < 0) q = scale(q, -1.0f);
      }
      QuatKey key;
      key.value = q;
      clip.quat_keys.push_back(key);
      if (cubic) clip.quat_tangents.push_back({quat_at(k, 0), quat_at(k, 2)});
    }
    if (raw.interpolation == Interpolation::kLinear) {
      for (std::size_t k = 0; k + 1 < n; ++k) {
        QuatKey& key = clip.quat_keys[tr.first_value + k];
        const Quat a = key.value, b = clip.quat_keys[tr.first_value + k + 1].value;
        const double d = std::clamp(double(a.x) * b.x + double(a.y) * b.y + double(a.z) * b.z + double(a.w) * b.w, -1.0, 1.0);
        const double th = std::acos(d);
        key.theta = float(th);
        key.sinc_inv = th > 1e-12 ? float(th / std::sin(th)) : 1.0f;
      }
    }
    return tr;
  }
};

}  // namespace

Clip build_clip(std::string name, const std::vector<Transform>& rest_pose,
                const std::vector<RawNodeChannels>& channels) {
  Clip clip;
  clip.name = std::move(name);
  clip.interpolation_mask = 0;  // the packer adds each animated track's mode
  Packer p{clip, {}};
  clip.tracks.reserve(rest_pose.size());
  for (std::size_t i = 0; i < rest_pose.size(); ++i) {
    clip.tracks.push_back({p.vec_track(channels[i].translation, rest_pose[i].translation),
                           p.quat_track(channels[i].rotation, rest_pose[i].rotation),
                           p.vec_track(channels[i].scale, rest_pose[i].scale)});
    for (const RawTrack* t : {&channels[i].translation, &channels[i].rotation, &channels[i].scale})
      if (!t->times.empty()) clip.duration = std::max(clip.duration, t->times.back());
  }
  return clip;
}

Clip build_rest_clip(const std::vector<Transform>& rest_pose) {
  return build_clip("rest", rest_pose, std::vector<RawNodeChannels>(rest_pose.size()));
}

}  // namespace posecast::anim
