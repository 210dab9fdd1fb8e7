#include "anim/sampling.h"

#include <algorithm>
#include <cstring>

#include "anim/simd.h"
#include "anim/simd_path.h"
#if defined(POSECAST_HAVE_SSE)
#include "anim/simd_avx2.h"
#endif

namespace posecast::anim {

void SamplingContext::resize(std::size_t max_nodes) {
  max_time_tracks_ = max_nodes * 3;
  intervals_ = std::make_unique<Interval[]>(max_time_tracks_);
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

using Interval = SamplingContext::Interval;

[[gnu::always_inline]] inline Vec3 sample_vec(const Clip& clip, const Track& tr, const Interval& iv, float t) {
  const Vec3* v = clip.vec_values.data() + tr.first_value;
  const uint32_t c = iv.cursor;
  if (tr.interpolation == Interpolation::kLinear) [[likely]] {
    const float u = iv.u;
    const Vec3 a = v[c], b = v[c + 1];
    // a(1-u) + bu is exact at u = 0 and u = 1, so samples at keys equal the keys.
    return {a.x * (1 - u) + b.x * u, a.y * (1 - u) + b.y * u, a.z * (1 - u) + b.z * u};
  }
  if (tr.interpolation == Interpolation::kStep) return v[iv.step];
  const float* times = clip.key_times(tr);
  const Hermite h(t, times[c], times[c + 1]);
  const VecTangents* tan = clip.vec_tangents.data() + tr.first_tangent;
  return v[c] * h.h00 + tan[c].out * h.h10 + v[c + 1] * h.h01 + tan[c + 1].in * h.h11;
}

// sample_vec written to out; the LINEAR case in one SSE lerp (the same floats).
[[gnu::always_inline]] inline void sample_vec_to(const Clip& clip, const Track& tr, const Interval& iv, float t, Vec3& out) {
#if defined(POSECAST_HAVE_SSE)
  if (tr.interpolation == Interpolation::kLinear) [[likely]] {
    simd::sse::store3(&out.x, simd::sse::lerp_keys3(&clip.vec_values[tr.first_value + iv.cursor].x, iv.u));
    return;
  }
#endif
  out = sample_vec(clip, tr, iv, t);
}

[[gnu::always_inline]] inline Quat sample_quat(const Clip& clip, const Track& tr, const Interval& iv, float t) {
  const QuatKey* keys = clip.quat_keys.data() + tr.first_value;
  const uint32_t c = iv.cursor;
  if (tr.interpolation == Interpolation::kLinear) [[likely]] {
    // Slerp without trig: sin(u th) / sin(th) = u sinc(u th) / sinc(th),
    // with th and 1 / sinc(th) precomputed per interval (clip.h).
    return simd::slerp_keys(keys[c], keys[c + 1], iv.u);
  }
  if (tr.interpolation == Interpolation::kStep) return keys[iv.step].value;
  const float* times = clip.key_times(tr);
  const Hermite h(t, times[c], times[c + 1]);
  const QuatTangents* tan = clip.quat_tangents.data() + tr.first_tangent;
  const Quat a = keys[c].value, b0 = tan[c].out, a1 = tan[c + 1].in, b = keys[c + 1].value;
  const Quat q{a.x * h.h00 + b0.x * h.h10 + b.x * h.h01 + a1.x * h.h11,
               a.y * h.h00 + b0.y * h.h10 + b.y * h.h01 + a1.y * h.h11,
               a.z * h.h00 + b0.z * h.h10 + b.z * h.h01 + a1.z * h.h11,
               a.w * h.h00 + b0.w * h.h10 + b.w * h.h01 + a1.w * h.h11};
  const float len2 = dot(q, q);
  return len2 > 0 ? scale(q, 1.0f / std::sqrt(len2)) : Quat{};
}

// The interval of time track k at t, from the cursor hint `iv.cursor`.
[[gnu::always_inline]] inline void locate(const Clip& c, std::size_t k, float t, Interval& iv) {
  const TimeTrack& tt = c.time_tracks[k];
  const float* times = c.times.data() + tt.first_key;
  const uint32_t i = iv.cursor = find_interval(times, tt.key_count, t, iv.cursor);
  iv.u = std::clamp((t - times[i]) * c.inv_dt[tt.first_key + i], 0.0f, 1.0f);
  iv.step = t >= times[i + 1] ? i + 1 : i;
}

}  // namespace

Transform sample_node(const Clip& clip, std::size_t node, float time) {
  const NodeTracks& tracks = clip.tracks[node];
  Interval t{}, r{}, s{};
  locate(clip, tracks.translation.time_track, time, t);
  locate(clip, tracks.rotation.time_track, time, r);
  locate(clip, tracks.scale.time_track, time, s);
  return {sample_vec(clip, tracks.translation, t, time), sample_quat(clip, tracks.rotation, r, time),
          sample_vec(clip, tracks.scale, s, time)};
}

namespace {

#if defined(POSECAST_HAVE_SSE)
// The nodes in blocks of W: each node's LINEAR translation and scale in one
// lerp each, stored four floats wide, then the block's rotations, W tracks
// at once where all W are LINEAR (almost always: one predictable branch per
// block), the rare others per node. The wide stores run over into the
// node's rotation (the translation's fourth lane into rotation.x, the
// scale's first into rotation.w), which is written after them. Returns
// where the blocks end: the caller samples the rest per node. kAllLinear:
// the clip has no STEP or CUBICSPLINE track (its interpolation_mask; the
// constant tracks are LINEAR), so no track's mode is read.
template <int W, bool kAllLinear, typename SlerpBlock>
[[gnu::always_inline]] inline std::size_t sample_blocks(const Clip& c, const Interval* intervals, float time,
                                                        std::span<Transform> output, SlerpBlock slerp_block) {
  // The arrays' addresses in locals: the vector stores may alias anything, so
  // the compiler would reload them from the Clip after every store.
  const NodeTracks* const all_tracks = c.tracks.data();
  const Vec3* const vec_values = c.vec_values.data();
  const QuatKey* const quat_keys = c.quat_keys.data();
  Transform* const outputs = output.data();
  const std::size_t n = c.node_count();
  std::size_t i = 0;
  for (; i + W <= n; i += W) {
    const NodeTracks* tracks = all_tracks + i;
    bool all_linear = true;
    if constexpr (!kAllLinear)
      for (int k = 0; k < W; ++k) all_linear &= tracks[k].rotation.interpolation == Interpolation::kLinear;
    for (int k = 0; k < W; ++k) {
      Transform& out = outputs[i + k];
      const Track& t = tracks[k].translation;
      const Interval& t_iv = intervals[t.time_track];
      if (kAllLinear || t.interpolation == Interpolation::kLinear) [[likely]] {
        _mm_storeu_ps(&out.translation.x, simd::sse::lerp_keys3(&vec_values[t.first_value + t_iv.cursor].x, t_iv.u));
      } else {
        out.translation = sample_vec(c, t, t_iv, time);
      }
      const Track& s = tracks[k].scale;
      const Interval& s_iv = intervals[s.time_track];
      if (kAllLinear || s.interpolation == Interpolation::kLinear) [[likely]] {
        _mm_storeu_ps(&out.rotation.w, simd::sse::lerp_keys3_high(&vec_values[s.first_value + s_iv.cursor].x, s_iv.u));
      } else {
        out.scale = sample_vec(c, s, s_iv, time);
      }
    }
    if (all_linear) [[likely]] {
      const QuatKey* first[W];
      float u[W];
      for (int k = 0; k < W; ++k) {
        const Track& r = tracks[k].rotation;
        const Interval& iv = intervals[r.time_track];
        first[k] = quat_keys + r.first_value + iv.cursor;
        u[k] = iv.u;
      }
      slerp_block(first, u, outputs + i);
    } else {
      for (int k = 0; k < W; ++k) outputs[i + k].rotation = sample_quat(c, tracks[k].rotation, intervals[tracks[k].rotation.time_track], time);
    }
  }
  return i;
}

bool only_linear(const Clip& c) { return (c.interpolation_mask & ~(1u << unsigned(Interpolation::kLinear))) == 0; }

std::size_t sample_blocks_sse(const Clip& c, const Interval* intervals, float time, std::span<Transform> output) {
  auto slerp4 = [](const QuatKey* const first[4], const float u[4], Transform* out) {
    simd::sse::slerp_keys4(first, u, out);
  };
  return only_linear(c) ? sample_blocks<4, true>(c, intervals, time, output, slerp4)
                        : sample_blocks<4, false>(c, intervals, time, output, slerp4);
}

// EXACT: no FMA, so the eight-wide path gives the SSE path's floats.
POSECAST_AVX2_EXACT std::size_t sample_blocks_avx2(const Clip& c, const Interval* intervals, float time,
                                                   std::span<Transform> output) {
  auto slerp8 = [](const QuatKey* const first[8], const float u[8], Transform* out) POSECAST_AVX2_EXACT {
    simd::avx2::slerp_keys8(first, u, out);
  };
  return only_linear(c) ? sample_blocks<8, true>(c, intervals, time, output, slerp8)
                        : sample_blocks<8, false>(c, intervals, time, output, slerp8);
}
#endif

}  // namespace

bool SamplingJob::Validate() const {
  bool valid = clip != nullptr && context != nullptr;
  if (!valid) return false;
  valid &= context->max_time_tracks() >= clip->time_tracks.size();
  valid &= output.size() >= clip->node_count();
  valid &= std::isfinite(time);
  return valid;
}

bool SamplingJob::Run() const {
  if (!Validate()) return false;
  const Clip& c = *clip;
  Interval* intervals = context->intervals_.get();
  if (context->clip_ != clip) {
    std::memset(static_cast<void*>(intervals), 0, c.time_tracks.size() * sizeof(Interval));
    context->clip_ = clip;
  }
  // Once per distinct time array: the interval and the fraction into it.
  for (std::size_t k = 0; k < c.time_tracks.size(); ++k) locate(c, k, time, intervals[k]);
  const std::size_t n = c.node_count();
  std::size_t i = 0;
#if defined(POSECAST_HAVE_SSE)
  i = simd_path() == SimdPath::kAvx2 ? sample_blocks_avx2(c, intervals, time, output)
                                     : sample_blocks_sse(c, intervals, time, output);
#endif
  for (; i < n; ++i) {
    const NodeTracks& tracks = c.tracks[i];
    Transform& out = output[i];
    sample_vec_to(c, tracks.translation, intervals[tracks.translation.time_track], time, out.translation);
    out.rotation = sample_quat(c, tracks.rotation, intervals[tracks.rotation.time_track], time);
    sample_vec_to(c, tracks.scale, intervals[tracks.scale.time_track], time, out.scale);
  }
  return true;
}

}  // namespace posecast::anim
