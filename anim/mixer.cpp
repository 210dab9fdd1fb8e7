#include "anim/mixer.h"

#include <algorithm>
#include <cmath>

#include "anim/blending.h"

namespace posecast::anim {

namespace {
float smoothstep(double p) {
  const double x = std::clamp(p, 0.0, 1.0);
  return float(x * x * (3 - 2 * x));
}
}  // namespace

float Mixer::Slot::weight() const {
  if (fade_duration <= 0) return to;
  return from + (to - from) * smoothstep(fade_elapsed / fade_duration);
}

Mixer::Mixer(std::size_t node_count, std::span<const Transform> rest_pose)
    : rest_pose_(rest_pose), node_count_(node_count) {
  for (Slot& s : slots_) s.context.resize(node_count);
}

void Mixer::list_active() {
  active_count_ = 0;
  for (std::size_t k = 0; k < slots_.size(); ++k)
    if (slots_[k].active) active_[active_count_++] = uint8_t(k);
}

Mixer::Slot* Mixer::free_slot() {
  for (Slot& s : slots_)
    if (!s.active) return &s;
  // All taken: drop the fading-out slot with the least weight.
  Slot* least = nullptr;
  for (Slot& s : slots_)
    if (s.to == 0 && (!least || s.weight() < least->weight())) least = &s;
  if (least) least->active = false;
  return least;
}

bool Mixer::play(std::span<const MixerLayer> layers, double fade_seconds) {
  if (layers.size() > kMaxBlendLayers || !(fade_seconds >= 0) || !std::isfinite(fade_seconds)) return false;
  for (const MixerLayer& l : layers) {
    if (!l.clip || !(l.weight >= 0) || !std::isfinite(l.weight)) return false;
    if (!l.mask.empty() && l.mask.size() < node_count_) return false;
  }
  // The clocks of clips that play already, before their slots fade or go.
  std::array<double, kMaxBlendLayers> start{};
  for (std::size_t k = 0; k < layers.size(); ++k) {
    float best = -1;
    for (const Slot& s : slots_)
      if (s.active && s.layer.clip == layers[k].clip && s.weight() > best) best = s.weight(), start[k] = s.time;
  }
  const bool fade = fade_seconds > 0;
  for (Slot& s : slots_) {
    if (!s.active) continue;
    if (!fade) {
      s.active = false;
      continue;
    }
    s.from = s.weight();
    s.to = 0;
    s.fade_elapsed = 0;
    s.fade_duration = fade_seconds;
  }
  for (std::size_t k = 0; k < layers.size(); ++k) {
    Slot* s = free_slot();
    if (!s) return false;  // cannot happen: at most kMaxBlendLayers slots are taken by this loop
    s->layer = layers[k];
    s->active = true;
    s->time = s->time_before_advance = start[k];
    s->from = fade ? 0.0f : layers[k].weight;
    s->to = layers[k].weight;
    s->fade_elapsed = 0;
    s->fade_duration = fade ? fade_seconds : 0;
  }
  list_active();
  return true;
}

void Mixer::set_rate(double rate, double ramp_seconds) {
  rate_target_ = rate;
  if (ramp_seconds > 0) {
    rate_step_per_s_ = std::fabs(rate - rate_) / ramp_seconds;
  } else {
    rate_ = rate;
    rate_step_per_s_ = 0;
  }
}

void Mixer::seek(double t) {
  for (Slot& s : slots_)
    if (s.active) {
      // Reduced here, in double: a clock left at 1e300 would never advance.
      const double d = s.layer.clip->duration;
      s.time = s.time_before_advance = d > 0 ? double(wrap_time(t, d, wrap_)) : 0.0;
    }
}

void Mixer::set_time(double t) {
  for (Slot& s : slots_) s.time = s.time_before_advance = t;
}

MixerState Mixer::state() const {
  MixerState out;
  for (std::size_t i = 0; i < active_count_; ++i) {
    const Slot& s = slots_[active_[i]];
    out.slots[out.slot_count++] = {.clip_index = s.layer.clip_index, .mask_index = s.layer.mask_index,
                                   .additive = s.layer.additive, .time = s.time, .from = s.from, .to = s.to,
                                   .fade_elapsed = s.fade_elapsed, .fade_duration = s.fade_duration};
  }
  out.rate = rate_;
  out.rate_target = rate_target_;
  out.rate_step_per_s = rate_step_per_s_;
  out.paused = paused_;
  out.wrap = wrap_;
  return out;
}

bool Mixer::restore(const MixerState& state, std::span<const MixerLayer> layers) {
  const auto finite_non_negative = [](double v) { return std::isfinite(v) && v >= 0; };
  if (state.slot_count > kMaxMixerSlots || layers.size() != state.slot_count) return false;
  if (!std::isfinite(state.rate) || !std::isfinite(state.rate_target) || !finite_non_negative(state.rate_step_per_s))
    return false;
  for (std::size_t k = 0; k < state.slot_count; ++k) {
    const MixerSlotState& s = state.slots[k];
    if (!layers[k].clip || (!layers[k].mask.empty() && layers[k].mask.size() < node_count_)) return false;
    if (!std::isfinite(s.time) || !finite_non_negative(s.from) || !finite_non_negative(s.to) ||
        !finite_non_negative(s.fade_elapsed) || !finite_non_negative(s.fade_duration))
      return false;
  }
  for (Slot& s : slots_) s.active = false;
  // Slots 0..n-1 in the state's order: the blend sums layers in slot order.
  for (std::size_t k = 0; k < state.slot_count; ++k) {
    const MixerSlotState& from = state.slots[k];
    Slot& s = slots_[k];
    s.layer = layers[k];
    s.layer.clip_index = from.clip_index;
    s.layer.mask_index = from.mask_index;
    s.layer.additive = from.additive;
    s.active = true;
    s.time = s.time_before_advance = from.time;
    s.from = from.from;
    s.to = from.to;
    s.fade_elapsed = from.fade_elapsed;
    s.fade_duration = from.fade_duration;
  }
  rate_ = state.rate;
  rate_target_ = state.rate_target;
  rate_step_per_s_ = state.rate_step_per_s;
  paused_ = state.paused;
  wrap_ = state.wrap;
  list_active();
  return true;
}

void Mixer::advance(double dt) {
  for (std::size_t i = 0; i < active_count_; ++i) slots_[active_[i]].time_before_advance = slots_[active_[i]].time;
  if (!paused_) {
    // The ramp moves the rate first, so a ramp of one tick reaches its target in that tick.
    if (rate_ != rate_target_) {
      const double step = rate_step_per_s_ * dt;
      rate_ = std::fabs(rate_target_ - rate_) <= step ? rate_target_
              : rate_ < rate_target_                  ? rate_ + step
                                                      : rate_ - step;
    }
    for (std::size_t i = 0; i < active_count_; ++i) slots_[active_[i]].time += rate_ * dt;
  }
  bool ended = false;
  for (std::size_t i = 0; i < active_count_; ++i) {
    Slot& s = slots_[active_[i]];
    if (s.fade_duration <= 0) continue;
    s.fade_elapsed += dt;
    if (s.fade_elapsed >= s.fade_duration) {
      s.fade_duration = 0;  // settled at `to`
      if (s.to == 0) s.active = false, ended = true;
    }
  }
  if (ended) list_active();
}

void Mixer::prefetch_state() const {
  const auto* first_slot_end = reinterpret_cast<const std::byte*>(&slots_[1]);
  prefetch_lines(this, std::size_t(first_slot_end - reinterpret_cast<const std::byte*>(this)));
}

void Mixer::prefetch_playing() const {
  for (std::size_t k = 0; k < active_count_; ++k) {
    const Slot& s = slots_[active_[k]];
    prefetch_lines(&s, sizeof s);
    s.context.prefetch(s.layer.clip->time_tracks.size());
  }
}

bool Mixer::evaluate(std::span<Transform> output, MixerScratch& scratch) {
  if (output.size() < node_count_ || scratch.max_nodes() < node_count_) return false;
  Slot* single = nullptr;
  const std::size_t active = active_count_;
  float best = -1;
  for (std::size_t i = 0; i < active; ++i) {
    Slot& s = slots_[active_[i]];
    if (!s.layer.additive && s.weight() > best) {
      best = s.weight();
      dominant_clip_ = s.layer.clip_index;
      dominant_time_ = s.sample_time(wrap_);
      single = &s;
    }
  }
  if (active == 0) {  // nothing plays (play({}) or every layer faded out): the rest pose
    std::copy(rest_pose_.begin(), rest_pose_.end(), output.begin());
    blended_ = true;
    dominant_time_ = 0;
    return true;
  }
  // One unmasked layer at or above the rest-pose threshold blends to itself
  // exactly (its weight cancels in the normalisation): sample it directly.
  if (active == 1 && single && single->layer.mask.empty() && single->weight() >= kDefaultBlendThreshold) {
    blended_ = false;
    return SamplingJob{.clip = single->layer.clip, .time = dominant_time_, .context = &single->context, .output = output}.Run();
  }
  blended_ = true;
  std::array<BlendLayer, kMaxMixerSlots> normal{}, additive{};
  std::size_t normal_count = 0, additive_count = 0;
  bool ok = true;
  for (std::size_t i = 0; i < active; ++i) {
    Slot& s = slots_[active_[i]];
    const std::span<Transform> locals(scratch.locals_.data() + i * scratch.max_nodes_, node_count_);
    ok &= SamplingJob{.clip = s.layer.clip, .time = s.sample_time(wrap_), .context = &s.context, .output = locals}.Run();
    const BlendLayer l{locals, s.weight(), s.layer.mask};
    (s.layer.additive ? additive[additive_count++] : normal[normal_count++]) = l;
  }
  const BlendingJob job{.layers = {normal.data(), normal_count}, .additive_layers = {additive.data(), additive_count},
                        .rest_pose = rest_pose_, .output = output};
  return ok && job.Run();
}

bool Mixer::root_motion(int root, PlanarMotion& out) const {
  if (root < 0 || std::size_t(root) >= node_count_) return false;
  double x = 0, z = 0, yaw = 0, sum = 0;
  for (std::size_t i = 0; i < active_count_; ++i) {
    const Slot& s = slots_[active_[i]];
    if (s.layer.additive) continue;
    const float w = s.weight() * (s.layer.mask.empty() ? 1.0f : std::max(0.0f, s.layer.mask[std::size_t(root)]));
    if (!(w > 0)) continue;
    PlanarMotion d;
    if (!RootMotionJob{.clip = s.layer.clip, .root = root, .from = s.time_before_advance, .to = s.time, .wrap = wrap_, .output = &d}
             .Run())
      continue;  // a clip of other nodes than the mixer's: it does not move the root
    x += w * d.x, z += w * d.z, yaw += w * d.yaw, sum += w;
  }
  const double norm = std::max(sum, double(kDefaultBlendThreshold));
  out = {x / norm, z / norm, yaw / norm};
  return true;
}

}  // namespace posecast::anim
