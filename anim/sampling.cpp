#include "anim/sampling.h"

#include <algorithm>
#include <cstring>

#include "anim/simd.h"

namespace posecast::anim {

void SamplingContext::resize(std::size_t max_nodes) {
  cursors_ = std::make_unique<uint32_t[]>(max_nodes * 3);
  max_nodes_ = max_nodes;
  clip_ = nullptr;
}

namespace {

// The glTF Hermite basis with the tangent weights already scaled by td.
struct Hermite {
  float h00, h10, h01, h11;
  Hermite(float t, float t0, float t1) {
    const float td = t1 - t0;
    const float u = td > 0 ? std::clamp((t - t0) / td, 0.0f, 1.0f) : 0.0f;
    const float u2 = u * u, u3 = u2 * u;
    h00 = 2 * u3 - 3 * u2 + 1;
    h10 = (u3 - 2 * u2 + u) * td;
    h01 = -2 * u3 + 3 * u2;
    h11 = (u3 - u2) * td;
  }
};

[[gnu::always_inline]] inline Vec3 sample_vec(const Clip& clip, const Track& tr, float t, uint32_t& cursor) {
  const VecKey* keys = clip.vec_keys.data() + tr.first_key;
  const uint32_t c = cursor = find_key_interval(keys, tr.key_count, t, cursor);
  const VecKey& k0 = keys[c];
  const VecKey& k1 = keys[c + 1];
  if (tr.interpolation == Interpolation::kLinear) [[likely]] {
    const float u = std::clamp((t - k0.time) * k0.inv_dt, 0.0f, 1.0f);
    const Vec3 a = k0.value, b = k1.value;
    // a(1-u) + bu is exact at u = 0 and u = 1, so samples at keys equal the keys.
    return {a.x * (1 - u) + b.x * u, a.y * (1 - u) + b.y * u, a.z * (1 - u) + b.z * u};
  }
  if (tr.interpolation == Interpolation::kStep) return t >= k1.time ? k1.value : k0.value;
  const Hermite h(t, k0.time, k1.time);
  const VecTangents* tan = clip.vec_tangents.data() + tr.first_tangent;
  return k0.value * h.h00 + tan[c].out * h.h10 + k1.value * h.h01 + tan[c + 1].in * h.h11;
}

[[gnu::always_inline]] inline Quat sample_quat(const Clip& clip, const Track& tr, float t, uint32_t& cursor) {
  const QuatKey* keys = clip.quat_keys.data() + tr.first_key;
  const uint32_t c = cursor = find_key_interval(keys, tr.key_count, t, cursor);
  const QuatKey& k0 = keys[c];
  const QuatKey& k1 = keys[c + 1];
  if (tr.interpolation == Interpolation::kLinear) [[likely]] {
    // Slerp without trig: sin(u th) / sin(th) = u sinc(u th) / sinc(th),
    // with th and 1 / sinc(th) precomputed per interval (clip.h).
    return simd::slerp_keys(k0, k1, std::clamp((t - k0.time) * k0.inv_dt, 0.0f, 1.0f));
  }
  if (tr.interpolation == Interpolation::kStep) return t >= k1.time ? k1.value : k0.value;
  const Hermite h(t, k0.time, k1.time);
  const QuatTangents* tan = clip.quat_tangents.data() + tr.first_tangent;
  const Quat a = k0.value, b0 = tan[c].out, a1 = tan[c + 1].in, b = k1.value;
  const Quat q{a.x * h.h00 + b0.x * h.h10 + b.x * h.h01 + a1.x * h.h11,
               a.y * h.h00 + b0.y * h.h10 + b.y * h.h01 + a1.y * h.h11,
               a.z * h.h00 + b0.z * h.h10 + b.z * h.h01 + a1.z * h.h11,
               a.w * h.h00 + b0.w * h.h10 + b.w * h.h01 + a1.w * h.h11};
  const float len2 = dot(q, q);
  return len2 > 0 ? scale(q, 1.0f / std::sqrt(len2)) : Quat{};
}

}  // namespace

bool SamplingJob::Validate() const {
  bool valid = clip != nullptr && context != nullptr;
  if (!valid) return false;
  valid &= context->max_nodes() >= clip->node_count();
  valid &= output.size() >= clip->node_count();
  valid &= std::isfinite(time);
  return valid;
}

bool SamplingJob::Run() const {
  if (!Validate()) return false;
  const std::size_t n = clip->node_count();
  uint32_t* cursors = context->cursors_.get();
  if (context->clip_ != clip) {
    std::memset(cursors, 0, n * 3 * sizeof(uint32_t));
    context->clip_ = clip;
  }
  const Clip& c = *clip;
  for (std::size_t i = 0; i < n; ++i) {
    const NodeTracks& tracks = c.tracks[i];
    Transform& out = output[i];
    out.translation = sample_vec(c, tracks.translation, time, cursors[3 * i]);
    out.rotation = sample_quat(c, tracks.rotation, time, cursors[3 * i + 1]);
    out.scale = sample_vec(c, tracks.scale, time, cursors[3 * i + 2]);
  }
  return true;
}

}  // namespace posecast::anim
