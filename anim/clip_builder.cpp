#include <algorithm>
#include <cmath>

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

struct Packer {
  Clip& clip;

  // Appends the key times of a track; a single key is stored twice so that
  // every interval has two ends.
  uint32_t push_times(const std::vector<float>& t, Interpolation interp) {
    const auto first = static_cast<uint32_t>(clip.times.size());
    const std::size_t n = std::max<std::size_t>(t.size(), 2);
    for (std::size_t k = 0; k < n; ++k) clip.times.push_back(t[std::min(k, t.size() - 1)]);
    for (std::size_t k = 0; k < n; ++k) {
      double dt = k + 1 < n ? double(clip.times[first + k + 1]) - clip.times[first + k] : 0.0;
      clip.inv_dt.push_back(dt > 0 && interp != Interpolation::kStep ? float(1.0 / dt) : 0.0f);
      clip.theta.push_back(0.0f);
      clip.sinc_inv.push_back(1.0f);
    }
    return first;
  }

  Track vec_track(const RawTrack& raw, Vec3 rest) {
    Track tr;
    if (raw.times.empty()) {
      tr.first_key = push_times({0.0f}, Interpolation::kLinear);
      tr.key_count = 2;
      tr.first_value = static_cast<uint32_t>(clip.vec_values.size());
      clip.vec_values.push_back(rest);
      clip.vec_values.push_back(rest);
      return tr;
    }
    tr.animated = true;
    tr.interpolation = raw.interpolation;
    tr.first_key = push_times(raw.times, raw.interpolation);
    tr.key_count = static_cast<uint32_t>(std::max<std::size_t>(raw.times.size(), 2));
    tr.first_value = static_cast<uint32_t>(clip.vec_values.size());
    const std::size_t per_key = raw.interpolation == Interpolation::kCubicSpline ? 3 : 1;
    for (std::size_t k = 0; k < tr.key_count; ++k) {
      const std::size_t src = std::min<std::size_t>(k, raw.times.size() - 1);
      for (std::size_t e = 0; e < per_key; ++e) {
        const float* v = &raw.values[(src * per_key + e) * 3];
        clip.vec_values.push_back({v[0], v[1], v[2]});
      }
    }
    clip.interpolation_mask |= uint8_t(1u << unsigned(raw.interpolation));
    return tr;
  }

  Track quat_track(const RawTrack& raw, Quat rest) {
    Track tr;
    const bool animated = !raw.times.empty();
    tr.animated = animated;
    tr.interpolation = animated ? raw.interpolation : Interpolation::kLinear;
    tr.first_key = animated ? push_times(raw.times, raw.interpolation)
                            : push_times({0.0f}, Interpolation::kLinear);
    tr.key_count = static_cast<uint32_t>(std::max<std::size_t>(raw.times.size(), 2));
    tr.first_value = static_cast<uint32_t>(clip.quat_values.size());
    if (!animated) {
      clip.quat_values.push_back(normalize(rest));
      clip.quat_values.push_back(normalize(rest));
      return tr;
    }
    clip.interpolation_mask |= uint8_t(1u << unsigned(raw.interpolation));
    const bool cubic = raw.interpolation == Interpolation::kCubicSpline;
    const std::size_t per_key = cubic ? 3 : 1;
    for (std::size_t k = 0; k < tr.key_count; ++k) {
      const std::size_t src = std::min<std::size_t>(k, raw.times.size() - 1);
      for (std::size_t e = 0; e < per_key; ++e) {
        const float* v = &raw.values[(src * per_key + e) * 4];
        Quat q{v[0], v[1], v[2], v[3]};
        // Cubic values and tangents are used as given (the spline is linear in
        // them); linear/step keys are unit and on the predecessor's hemisphere.
        if (!cubic) {
          q = normalize(q);
          if (k > 0 && dot(clip.quat_values.back(), q) < 0) q = scale(q, -1.0f);
        }
        clip.quat_values.push_back(q);
      }
    }
    if (raw.interpolation == Interpolation::kLinear) {
      for (std::size_t k = 0; k + 1 < tr.key_count; ++k) {
        const Quat a = clip.quat_values[tr.first_value + k];
        const Quat b = clip.quat_values[tr.first_value + k + 1];
        const double d = std::clamp(double(a.x) * b.x + double(a.y) * b.y + double(a.z) * b.z +
                                        double(a.w) * b.w, -1.0, 1.0);
        const double th = std::acos(d);
        clip.theta[tr.first_key + k] = float(th);
        clip.sinc_inv[tr.first_key + k] = th > 1e-12 ? float(th / std::sin(th)) : 1.0f;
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
  Packer p{clip};
  const std::size_t n = rest_pose.size();
  clip.translation_tracks.reserve(n);
  clip.rotation_tracks.reserve(n);
  clip.scale_tracks.reserve(n);
  for (std::size_t i = 0; i < n; ++i) {
    clip.translation_tracks.push_back(p.vec_track(channels[i].translation, rest_pose[i].translation));
    clip.rotation_tracks.push_back(p.quat_track(channels[i].rotation, rest_pose[i].rotation));
    clip.scale_tracks.push_back(p.vec_track(channels[i].scale, rest_pose[i].scale));
    for (const RawTrack* t : {&channels[i].translation, &channels[i].rotation, &channels[i].scale})
      if (!t->times.empty()) clip.duration = std::max(clip.duration, t->times.back());
  }
  return clip;
}

}  // namespace posecast::anim
