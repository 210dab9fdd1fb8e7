#pragma once
// Mixer: one avatar's playing layers, crossfades and playback rate (after
// three.js's AnimationMixer / crossFadeTo, on ozz's BlendingJob). It owns a
// fixed set of kMaxMixerSlots slots, each with its clip, clock, fade and
// sampling context, all sized at construction: play(), advance() and
// evaluate() never allocate, lock or log, so the tick calls them. The slots'
// sampled poses are scratch that lives only inside one evaluate(), so they go
// in a MixerScratch that one thread shares among all the mixers it runs.
//
// play(layers, fade) replaces what plays by `layers` (at most kMaxBlendLayers):
// with fade = 0 at once; with fade > 0 every playing slot fades out and the
// new layers fade in over `fade` seconds, all clocks advancing, weights eased
// with smoothstep (3p^2 - 2p^3, so the weights' rates are 0 at both ends).
// A new layer whose clip (and additive flag) already plays keeps that
// slot's clock: re-requesting the walk under a new wave does not restart it.
// When a fade starts while another is running and no slot is free, the
// fading-out slot with the least weight is dropped (a pop of that weight:
// the price of a bounded, preallocated mixer).
//
// evaluate() samples every playing slot and blends them (normal layers,
// then additive ones, with their masks); one unmasked normal layer with a
// weight of at least kDefaultBlendThreshold is sampled straight into the
// output, exactly what a plain clip gives.
// Clip pointers and masks are the caller's and must outlive their use here.
#include <array>
#include <cstdint>
#include <span>
#include <vector>

#include "anim/clip.h"
#include "anim/limits.h"
#include "anim/playback.h"
#include "anim/root_motion.h"
#include "anim/sampling.h"

namespace posecast::anim {

// A crossfade keeps the old layers while the new ones come in.
inline constexpr std::size_t kMaxMixerSlots = 2 * kMaxBlendLayers;

struct MixerLayer {
  const Clip* clip = nullptr;      // an additive clip (make_additive_clip) when additive
  int clip_index = 0;              // reported in frames (PROTOCOL.md §6)
  float weight = 1;                // >= 0
  std::span<const float> mask = {};  // per node, or empty: every node
  int mask_index = -1;             // reported in state(): the caller's name for `mask`
  bool additive = false;
};

// A mixer's playback state by value, clips and masks as the caller's
// indices: it crosses threads and the wire (PROTOCOL.md §4 `state`) and
// rebuilds, through restore(), a mixer that evolves and evaluates as the
// original does from then on.
struct MixerSlotState {
  int32_t clip_index = 0;
  int32_t mask_index = -1;
  bool additive = false;
  double time = 0;  // unwrapped seconds
  float from = 0, to = 0;
  double fade_elapsed = 0, fade_duration = 0;
};

struct MixerState {
  std::array<MixerSlotState, kMaxMixerSlots> slots{};  // the playing ones, in blending order
  uint8_t slot_count = 0;
  double rate = 1, rate_target = 1, rate_step_per_s = 0;
  bool paused = false;
  WrapMode wrap = WrapMode::kLoop;
};

// Sample buffers for one Mixer::evaluate() at a time: kMaxMixerSlots poses
// of up to max_nodes nodes, in one allocation. The tick owns one for every
// avatar, instead of each avatar holding its own.
class MixerScratch {
 public:
  MixerScratch() = default;
  explicit MixerScratch(std::size_t max_nodes) : locals_(kMaxMixerSlots * max_nodes), max_nodes_(max_nodes) {}
  std::size_t max_nodes() const { return max_nodes_; }

 private:
  friend class Mixer;
  std::vector<Transform> locals_;
  std::size_t max_nodes_ = 0;
};

class Mixer {
 public:
  Mixer() = default;
  Mixer(std::size_t node_count, std::span<const Transform> rest_pose);
  Mixer(const Mixer&) = delete;
  Mixer& operator=(const Mixer&) = delete;
  Mixer(Mixer&&) = default;
  Mixer& operator=(Mixer&&) = default;

  // Returns false (and changes nothing) for more than kMaxBlendLayers layers,
  // a null clip, a negative or non-finite weight or fade, or a mask shorter
  // than the node count.
  bool play(std::span<const MixerLayer> layers, double fade_seconds);
  // The rate moves linearly from the current one to `rate` over `ramp_seconds`.
  void set_rate(double rate, double ramp_seconds);
  void set_paused(bool paused) { paused_ = paused; }
  // Every playing slot's clock to `t` seconds (reduced modulo its clip).
  void seek(double t);
  void set_wrap(WrapMode mode) { wrap_ = mode; }
  void set_time(double t);  // the start phase: every slot's unwrapped time

  // What plays now, by value. restore() makes this mixer play `state`, with
  // layers[k] the clip (additive when the slot is) and mask of state.slots[k];
  // false (and nothing changed) for a state play() could not have produced:
  // more slots than kMaxMixerSlots, a count unlike layers', a null clip, a
  // short mask, a negative or non-finite number.
  MixerState state() const;
  bool restore(const MixerState& state, std::span<const MixerLayer> layers);

  // Clocks by rate * dt (unless paused), fades and the rate ramp by dt.
  void advance(double dt);
  // Samples and blends into `output` (>= node count), through `scratch`
  // (max_nodes >= node count); false if either is too small (or a job's
  // Validate() fails, which sizes fixed at construction rule out).
  bool evaluate(std::span<Transform> output, MixerScratch& scratch);
  // For a mixer that runs soon (a tick's next avatar): prefetch_state()
  // starts fetching its state and its first slot; prefetch_playing(), once
  // those are in, the playing slots (a crossfade leaves the layer in
  // another slot, read here from memory) and their sampling cursors.
  void prefetch_state() const;
  void prefetch_playing() const;
  // The root motion (anim/root_motion.h) of node `root` over the last
  // advance(): each playing non-additive slot's RootMotionJob delta from its
  // clock before that advance to its clock now, weighted like the blend at
  // the root (weight x the mask's weight at `root`) and normalised by the
  // sum of those weights, or by kDefaultBlendThreshold when the sum is below
  // it (the rest pose, which fills the difference, does not move). Additive
  // layers carry no travel. The deltas are blended component-wise (x, z,
  // yaw): they are one tick's motion, small, so this is the blend of the
  // motions. A jump of the clocks (play, seek, set_time, restore) is not
  // motion: it moves nothing until the next advance. False (out untouched)
  // when `root` is not a node.
  bool root_motion(int root, PlanarMotion& out) const;

  // After evaluate(): whether the pose is more than one clip at one time
  // (several slots, a mask, an additive layer, or one layer whose weight is
  // below kDefaultBlendThreshold so the rest pose fills in), and the
  // dominant normal layer (largest weight) with its clip-local sample time.
  bool blended() const { return blended_; }
  int dominant_clip() const { return dominant_clip_; }
  float dominant_time() const { return dominant_time_; }
  double rate() const { return rate_; }
  bool paused() const { return paused_; }
  std::size_t playing() const { return active_count_; }

 private:
  struct Slot {
    MixerLayer layer;
    bool active = false;
    double time = 0;  // unwrapped seconds
    double time_before_advance = 0;  // `time` before the last advance() (root motion)
    float from = 0, to = 0;
    double fade_elapsed = 0, fade_duration = 0;  // duration 0: at `to`
    SamplingContext context;
    float weight() const;
    float sample_time(WrapMode wrap) const { return wrap_time(time, layer.clip->duration, wrap); }
  };
  std::span<const Transform> rest_pose_;
  std::size_t node_count_ = 0;
  WrapMode wrap_ = WrapMode::kLoop;
  double rate_ = 1, rate_target_ = 1, rate_step_per_s_ = 0;
  bool paused_ = false;
  bool blended_ = false;
  int dominant_clip_ = 0;
  float dominant_time_ = 0;
  // The active slots' indices in slot order, so the per-tick loops touch
  // only those (rebuilt when a slot starts or stops, which is rare).
  std::array<uint8_t, kMaxMixerSlots> active_{};
  std::size_t active_count_ = 0;
  // Last, so that the state above and the first slot are adjacent lines.
  std::array<Slot, kMaxMixerSlots> slots_;
  Slot* free_slot();
  void list_active();
};

}  // namespace posecast::anim
