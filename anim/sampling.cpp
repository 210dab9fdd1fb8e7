#include "anim/sampling.h"

#include <algorithm>
#include <cstring>

namespace posecast::anim {

void SamplingContext::resize(std::size_t max_nodes) {
  cursors_ = std::make_unique<uint32_t[]>(max_nodes * 3);
  max_nodes_ = max_nodes;
  clip_ = nullptr;
}

uint32_t find_interval(const float* times, uint32_t key_count, float t, uint32_t c) {
  const uint32_t last = key_count - 2;
  if (c > last) c = 0;
  if (t >= times[c]) {
    // Forward playback moves at most a key or two per tick: check those first.
    if (c == last || t < times[c + 1]) return c;
    ++c;
    if (c == last || t < times[c + 1]) return c;
  } else if (c == 0) {
    return 0;  // before the first key: hold it
  }
  // Seek or loop wrap: count the inner keys at or before t.
  const float* it = std::upper_bound(times + 1, times + last + 1, t);
  return static_cast<uint32_t>(it - (times + 1));
}

namespace {

// sin(x) / x on [0, pi/2] (Taylor to x^10; error < 4e-8 there).
inline float sinc(float x) {
  const float s = x * x;
  return 1.0f + s * (-1.0f / 6 + s * (1.0f / 120 + s * (-1.0f / 5040 + s * (1.0f / 362880 +
                                                                   s * (-1.0f / 39916800)))));
}

struct Hermite {
  float h00, h10, h01, h11;
  Hermite(float u, float td) {
    const float u2 = u * u, u3 = u2 * u;
    h00 = 2 * u3 - 3 * u2 + 1;
    h10 = (u3 - 2 * u2 + u) * td;
    h01 = -2 * u3 + 3 * u2;
    h11 = (u3 - u2) * td;
  }
};

inline float interval_u(const Clip& clip, const Track& tr, uint32_t c, float t) {
  const uint32_t k = tr.first_key + c;
  return std::clamp((t - clip.times[k]) * clip.inv_dt[k], 0.0f, 1.0f);
}

inline Vec3 sample_vec(const Clip& clip, const Track& tr, float t, uint32_t& cursor) {
  const float* times = clip.times.data() + tr.first_key;
  const uint32_t c = cursor = find_interval(times, tr.key_count, t, cursor);
  const Vec3* v = clip.vec_values.data() + tr.first_value;
  switch (tr.interpolation) {
    case Interpolation::kLinear: {
      const float u = interval_u(clip, tr, c, t);
      const Vec3 a = v[c], b = v[c + 1];
      // a(1-u) + bu is exact at u = 0 and u = 1, so samples at keys equal the keys.
      return {a.x * (1 - u) + b.x * u, a.y * (1 - u) + b.y * u, a.z * (1 - u) + b.z * u};
    }
    case Interpolation::kStep:
      return t >= times[c + 1] ? v[c + 1] : v[c];
    case Interpolation::kCubicSpline: {
      const float td = times[c + 1] - times[c];
      const float u = td > 0 ? std::clamp((t - times[c]) / td, 0.0f, 1.0f) : 0.0f;
      const Hermite h(u, td);
      const Vec3 p0 = v[3 * c + 1], b0 = v[3 * c + 2], a1 = v[3 * c + 3], p1 = v[3 * c + 4];
      return p0 * h.h00 + b0 * h.h10 + p1 * h.h01 + a1 * h.h11;
    }
  }
  return v[c];
}

inline Quat sample_quat(const Clip& clip, const Track& tr, float t, uint32_t& cursor) {
  const float* times = clip.times.data() + tr.first_key;
  const uint32_t c = cursor = find_interval(times, tr.key_count, t, cursor);
  const Quat* v = clip.quat_values.data() + tr.first_value;
  switch (tr.interpolation) {
    case Interpolation::kLinear: {
      // Exact slerp without trig: sin(u th)/sin(th) = u sinc(u th) / sinc(th),
      // with th and 1/sinc(th) precomputed per interval (clip.h).
      const uint32_t k = tr.first_key + c;
      const float u = interval_u(clip, tr, c, t);
      const float th = clip.theta[k], kinv = clip.sinc_inv[k];
      const float wa = (1 - u) * sinc((1 - u) * th) * kinv;
      const float wb = u * sinc(u * th) * kinv;
      const Quat a = v[c], b = v[c + 1];
      return {a.x * wa + b.x * wb, a.y * wa + b.y * wb, a.z * wa + b.z * wb, a.w * wa + b.w * wb};
    }
    case Interpolation::kStep:
      return t >= times[c + 1] ? v[c + 1] : v[c];
    case Interpolation::kCubicSpline: {
      const float td = times[c + 1] - times[c];
      const float u = td > 0 ? std::clamp((t - times[c]) / td, 0.0f, 1.0f) : 0.0f;
      const Hermite h(u, td);
      const Quat p0 = v[3 * c + 1], b0 = v[3 * c + 2], a1 = v[3 * c + 3], p1 = v[3 * c + 4];
      Quat q{p0.x * h.h00 + b0.x * h.h10 + p1.x * h.h01 + a1.x * h.h11,
             p0.y * h.h00 + b0.y * h.h10 + p1.y * h.h01 + a1.y * h.h11,
             p0.z * h.h00 + b0.z * h.h10 + p1.z * h.h01 + a1.z * h.h11,
             p0.w * h.h00 + b0.w * h.h10 + p1.w * h.h01 + a1.w * h.h11};
      const float len2 = dot(q, q);
      return len2 > 0 ? scale(q, 1.0f / std::sqrt(len2)) : Quat{};
    }
  }
  return v[c];
}

}  // namespace

bool SamplingJob::Validate() const {
  bool valid = clip != nullptr && context != nullptr;
  if (!valid) return false;
  const std::size_t n = clip->translation_tracks.size();
  valid &= clip->rotation_tracks.size() == n && clip->scale_tracks.size() == n;
  valid &= context->max_nodes() >= n;
  valid &= output.size() >= n;
  valid &= std::isfinite(time);
  return valid;
}

bool SamplingJob::Run() const {
  if (!Validate()) return false;
  const std::size_t n = clip->translation_tracks.size();
  uint32_t* cursors = context->cursors_.get();
  if (context->clip_ != clip) {
    std::memset(cursors, 0, n * 3 * sizeof(uint32_t));
    context->clip_ = clip;
  }
  const Clip& c = *clip;
  for (std::size_t i = 0; i < n; ++i) {
    Transform& out = output[i];
    out.translation = sample_vec(c, c.translation_tracks[i], time, cursors[3 * i]);
    out.rotation = sample_quat(c, c.rotation_tracks[i], time, cursors[3 * i + 1]);
    out.scale = sample_vec(c, c.scale_tracks[i], time, cursors[3 * i + 2]);
  }
  return true;
}

}  // namespace posecast::anim
