#include "server/avatar_sim.h"

#include <chrono>
#include <cstddef>
#include <new>

#include "anim/blending.h"
#include "anim/local_to_model.h"
#include "anim/palette.h"
#include "proto/describe.h"
#include "vmc/vmc_pose.h"

namespace posecast::server {

StreamKind stream_kind(proto::Encoding e, proto::Space s) {
  if (e == proto::Encoding::kTrsF32) return StreamKind::kTrsF32;
  if (e == proto::Encoding::kTrsQ) return StreamKind::kTrsQ;
  return s == proto::Space::kLocal ? StreamKind::kMat43Local
         : s == proto::Space::kModel ? StreamKind::kMat43Model
                                     : StreamKind::kMat43Palette;
}

proto::Encoding encoding_of(StreamKind k) {
  return k == StreamKind::kTrsF32 ? proto::Encoding::kTrsF32
         : k == StreamKind::kTrsQ ? proto::Encoding::kTrsQ
                                  : proto::Encoding::kMat43F32;
}

proto::Space space_of(StreamKind k) {
  return k == StreamKind::kMat43Model     ? proto::Space::kModel
         : k == StreamKind::kMat43Palette ? proto::Space::kPalette
                                          : proto::Space::kLocal;
}

AvatarSim::AvatarSim(uint32_t id, const LoadedAvatar& loaded, const AvatarSim* like)
    : cold_(std::make_unique<Cold>()), id_(id), priority_(loaded.spec.priority) {
  cold_->name = loaded.spec.name;
  cold_->source = loaded.source;
  cold_->spec = loaded.spec;
  cold_->asset = loaded.asset;
  const anim::SkinAsset& skin = cold_->asset->skins[loaded.spec.skin];
  skeleton_ = &skin.skeleton;
  cold_->clips = &skin.clips;
  if (cold_->clips->empty()) {
    cold_->rest_clip = anim::build_rest_clip(skeleton_->rest_pose);
  }
  cold_->clip_names = cold_->asset->clip_names;
  cold_->masks = loaded.masks;
  cold_->additive_clips.resize(cold_->clips->size());
  frame_.clip = loaded.clip;
  mixer_ = anim::Mixer(skeleton_->node_count(), skeleton_->rest_pose);
  mixer_.set_wrap(loaded.spec.wrap);
  cold_->requested_layers.layer_count = 1;
  cold_->requested_layers.layers[0] = {.clip = clip(frame_.clip), .clip_index = frame_.clip};
  play(cold_->requested_layers);
  mixer_.set_time(loaded.spec.phase);
  mixer_.set_rate(loaded.spec.rate, 0);
  current_clip = frame_.clip;
  current_rate = loaded.spec.rate;
  root_node_ = anim::root_motion_node(*skeleton_);
  set_root_motion(loaded.spec.root_motion);
  lod_policy_ = loaded.spec.lod;
  set_rate(lod_policy_ == proto::kLodAuto ? 1 : lod_policy_);
  current_lod = lod_policy_;
  const proto::SkeletonMessage msg = proto::describe_avatar(skin, cold_->clip_names, id_, cold_->name, cold_->source);
  proto::PoseLayout layout = proto::PoseLayout::from(msg);
  if (like != nullptr && proto::same_layout(*like->layout_, layout))
    layout_ = like->layout_;
  else
    layout_ = std::make_shared<const proto::PoseLayout>(std::move(layout));
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(msg));
  bytes->resize(proto::encode(msg, *bytes).value_or(0));
  cold_->skeleton_message = std::move(bytes);
}

AvatarSim::AvatarSim(uint32_t id, proto::SkeletonMessage skeleton, std::span<const StreamKind> kinds, std::string relay_server)
    : cold_(std::make_unique<Cold>()), id_(id), relayed_(true) {
  cold_->name = skeleton.avatar_name;
  cold_->source = skeleton.source;
  cold_->relay_server = std::move(relay_server);
  for (const proto::ClipInfo& c : skeleton.clips) cold_->clip_names.push_back(c.name);
  skeleton.avatar_id = id_;
  layout_ = std::make_shared<const proto::PoseLayout>(proto::PoseLayout::from(skeleton));
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(skeleton));
  bytes->resize(proto::encode(skeleton, *bytes).value_or(0));
  cold_->skeleton_message = std::move(bytes);
  for (const StreamKind k : kinds) {
    cold_->relayed_kinds[std::size_t(k)] = true;
    enable_stream(k);
  }
}

AvatarSim::~AvatarSim() = default;

SlotPool& AvatarSim::pool() {
  // Never destroyed, so that an avatar freed during static destruction still finds it.
  static SlotPool* const avatars = new SlotPool(sizeof(AvatarSim), alignof(AvatarSim));
  return *avatars;
}

void* AvatarSim::operator new(std::size_t bytes) {
  if (bytes != sizeof(AvatarSim)) throw std::bad_alloc();  // final: cannot happen
  return pool().allocate();
}

void AvatarSim::operator delete(void* p) noexcept { pool().release(p); }

PoseStream& AvatarSim::enable_stream(StreamKind k) {
  PoseStream& s = streams_[std::size_t(k)];
  s.enable(max_frame_bytes(k));
  // Release: the buffers happen-before the tick's acquire of the bit.
  enabled_kinds_.fetch_or(uint8_t(1u << std::size_t(k)), std::memory_order_release);
  cold_->io_enabled_kinds |= uint8_t(1u << std::size_t(k));
  return s;
}

std::size_t AvatarSim::max_frame_bytes(StreamKind k) const {
  return proto::max_pose_bytes(*layout_, encoding_of(k));
}

void AvatarSim::prefetch_tick_state() const {
  // From the object's start to its streams: the declaration order in avatar_sim.h.
  const auto* begin = reinterpret_cast<const std::byte*>(this);
  anim::prefetch_lines(begin, std::size_t(reinterpret_cast<const std::byte*>(&streams_) - begin));
  // enabled_kinds_ is beside the schedule that due() has just read.
  const unsigned enabled = enabled_kinds_.load(std::memory_order_relaxed);
  for (std::size_t k = 0; k < kStreamKinds; ++k)
    if ((enabled >> k & 1u) != 0) anim::prefetch_lines(&streams_[k], sizeof streams_[k]);
  mixer_.prefetch_state();
}

void AvatarSim::prefetch_tick_buffers() const {
  // Acquire, as encode_streams: an enabled stream's buffers are there.
  const unsigned enabled = enabled_kinds_.load(std::memory_order_acquire);
  for (std::size_t k = 0; k < kStreamKinds; ++k) {
    const PoseStream& s = streams_[k];
    // A stream stays enabled when its subscribers leave; encode skips it then.
    if ((enabled >> k & 1u) != 0 && s.subscribers.load(std::memory_order_relaxed) > 0) s.prefetch_back_buffer();
  }
  if (live_ == nullptr) mixer_.prefetch_playing();
}

const std::shared_ptr<SharedFrames>& AvatarSim::io_frames(StreamKind k) {
  std::shared_ptr<SharedFrames>& frames = cold_->io_frames[std::size_t(k)];
  if (!frames) frames = std::make_shared<SharedFrames>(max_frame_bytes(k));
  return frames;
}

int AvatarSim::find_mask(const std::string& name) const {
  for (std::size_t i = 0; i < cold_->masks.size(); ++i)
    if (cold_->masks[i].name == name) return int(i);
  return -1;
}

const anim::Clip* AvatarSim::additive_clip(int i) {
  auto& built = cold_->additive_clips[i];
  if (!built) {
    const anim::Clip& c = (*cold_->clips)[i];
    anim::SamplingContext context(c.node_count());
    std::vector<anim::Transform> first(c.node_count());
    (void)anim::SamplingJob{.clip = &c, .time = 0, .context = &context, .output = first}.Run();
    built = std::make_unique<const anim::Clip>(anim::make_additive_clip(c, first));
  }
  return built.get();
}

void AvatarSim::play(const AvatarCommand& c) {
  std::array<anim::MixerLayer, anim::kMaxBlendLayers> layers;
  for (std::size_t k = 0; k < c.layer_count; ++k) {
    const LayerCommand& l = c.layers[k];
    layers[k] = {.clip = l.clip, .clip_index = l.clip_index, .weight = l.weight,
                 .mask = l.mask >= 0 ? std::span<const float>(cold_->masks[l.mask].weights) : std::span<const float>(),
                 .mask_index = l.mask, .additive = l.additive};
  }
  // The handler checked every field, so play() accepts them.
  (void)mixer_.play({layers.data(), c.layer_count}, c.fade);
}

void AvatarSim::set_root_motion(anim::RootMotionMode mode) {
  root_motion_ = mode;
  current_root_motion.store(mode, std::memory_order_relaxed);
}

void AvatarSim::advance(double dt) {
  mixer_.advance(dt);
  anim::PlanarMotion step;
  if (root_motion_ != anim::RootMotionMode::kApply || live_ != nullptr || !mixer_.root_motion(root_node_, step)) return;
  world_ = anim::compose(world_, step);
}

void AvatarSim::apply(const AvatarCommand& c) {
  if (ahead_tick_ != 0) rewind();
  if (c.set_root_motion) set_root_motion(c.root_motion);
  if (c.set_layers) play(c);
  if (c.set_rate) mixer_.set_rate(c.rate, c.rate_ramp);
  if (c.set_paused) mixer_.set_paused(c.paused);
  if (c.seek) mixer_.seek(c.seek_time);
  if (c.set_lod) {
    lod_policy_ = c.lod;
    current_lod.store(lod_policy_, std::memory_order_relaxed);
    // A fixed rate takes over at once; "auto" starts from every tick and
    // leaves the rest to the budget.
    if (live_ == nullptr) set_rate(lod_policy_ == proto::kLodAuto ? 1 : lod_policy_);
  }
  // The command shows in this tick's frame, whatever the rate.
  next_update_tick_ = 0;
  mixer_changed_ = true;
  current_paused.store(mixer_.paused(), std::memory_order_relaxed);
}

void AvatarSim::set_live_source(LivePoseSource* source) {
  live_ = source;
  set_rate(1);  // a live pose is passed on as it comes
  live_state.store(LiveState::kWaiting, std::memory_order_relaxed);
  // Until a sender speaks, the rest pose.
  cold_->live_locals.assign(skeleton_->rest_pose.begin(), skeleton_->rest_pose.end());
  frame_.sample_time = 0;
  evaluate_live();
}

namespace {

anim::Transform inverse_rigid(const anim::Transform& t) {
  anim::Transform out;
  out.rotation = anim::conjugate(t.rotation);
  out.translation = anim::rotate(out.rotation, t.translation) * -1.0f;
  return out;
}

}  // namespace

// The received pose onto the skeleton. Rotations for every mapped bone, the
// position for Hips (and the root) only: a sender's bone lengths belong to
// its model, and applying them would stretch this one. Nodes folded into a
// bone on the way out (vmc::VmcRig) keep their pose; the bone's own local
// absorbs the difference. Joints the sender never sent keep their rest pose.
void AvatarSim::evaluate_live() {
  if (const LivePose* p = live_->take_latest()) {
    const vmc::VmcRig& rig = live_->rig();
    if (!rig.root_chain.empty()) {
      anim::Transform& top = cold_->live_locals[rig.root_chain.front()];
      top.translation = p->root.translation;
      top.rotation = p->root.rotation;
      for (std::size_t k = 1; k < rig.root_chain.size(); ++k) {
        cold_->live_locals[rig.root_chain[k]].translation = {};
        cold_->live_locals[rig.root_chain[k]].rotation = {};
      }
    }
    for (std::size_t i = 0; i < rig.bones.size(); ++i) {
      if (!p->received[i]) continue;
      const vmc::VmcBone& b = rig.bones[i];
      anim::Transform wanted = p->bones[i];
      if (i != 0) wanted.translation = skeleton_->rest_pose[b.node].translation;
      if (b.chain.size() > 1) {
        anim::Transform between;
        for (std::size_t k = 0; k + 1 < b.chain.size(); ++k) between = vmc::compose(between, cold_->live_locals[b.chain[k]]);
        wanted = vmc::compose(inverse_rigid(between), wanted);
      }
      anim::Transform& local = cold_->live_locals[b.node];
      local.translation = wanted.translation;
      local.rotation = wanted.rotation;
    }
    cold_->live_received_ns = p->received_ns;
  }
  const int64_t now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::steady_clock::now().time_since_epoch()).count();
  if (cold_->live_received_ns != 0)
    live_state.store(now - cold_->live_received_ns > kLiveStaleNs ? LiveState::kStale : LiveState::kLive,
                     std::memory_order_relaxed);
}

AvatarSim::FrameInfo AvatarSim::sample(std::span<anim::Transform> out, anim::MixerScratch& scratch) {
  (void)mixer_.evaluate(out, scratch);  // sized at creation (scratch: by the caller): cannot fail
  if (root_motion_ != anim::RootMotionMode::kOff && root_node_ >= 0)
    out[std::size_t(root_node_)] = anim::make_in_place(out[std::size_t(root_node_)]);
  return {.clip = mixer_.dominant_clip(), .sample_time = mixer_.dominant_time(), .blended = mixer_.blended(), .world = world_};
}

std::span<const anim::Transform> AvatarSim::evaluate(TickScratch& scratch) {
  if (live_ != nullptr) {
    evaluate_live();
    return cold_->live_locals;
  }
  const std::span<anim::Transform> pose = std::span(scratch.locals).first(skeleton_->node_count());
  frame_ = sample(pose, scratch.mixer);
  return pose;
}

void AvatarSim::publish_mirrors() {
  if (live_ != nullptr) return;
  current_clip.store(frame_.clip, std::memory_order_relaxed);
  current_blended.store(frame_.blended, std::memory_order_relaxed);
  current_rate.store(mixer_.rate(), std::memory_order_relaxed);
  if (root_motion_ != anim::RootMotionMode::kApply) return;
  current_world[0].store(float(frame_.world.x), std::memory_order_relaxed);
  current_world[2].store(float(frame_.world.z), std::memory_order_relaxed);
  current_world[3].store(float(frame_.world.yaw), std::memory_order_relaxed);
}

std::size_t AvatarSim::encode(uint64_t tick, std::span<const anim::Transform> pose, TickScratch& scratch) {
  if (mixer_changed_ && !live_ && !relayed_) cold_->mixer_history.record(tick, mixer_.state());
  mixer_changed_ = false;
  return encode_streams(tick, false, update_rate_, pose, scratch);
}

// An interpolated frame repeats the sequence of the exact frame before it
// (PROTOCOL.md §6) and goes only to the streams with fill subscribers.
std::size_t AvatarSim::encode_streams(uint64_t tick, bool interpolated, uint8_t rate,
                                      std::span<const anim::Transform> pose, TickScratch& scratch) {
  std::size_t frames = 0;
  bool produced = false;
  // Model space, computed at the first matrix stream that takes this frame
  // (the kinds are in that order: model before palette); TRS and local frames
  // carry the locals, and most avatars have no other subscriber.
  const std::span<anim::Mat34> models = std::span(scratch.models).first(pose.size());
  const std::span<anim::Mat34> model_joints = std::span(scratch.model_joints).first(layout_->joint_count);
  const std::span<anim::Mat34> palette = std::span(scratch.palette).first(layout_->joint_count);
  bool models_done = false;
  const bool root_moved = !live_ && root_motion_ != anim::RootMotionMode::kOff && root_node_ >= 0;
  const auto flags = uint16_t((!live_ && frame_.blended ? proto::kPoseFlagBlended : 0) |
                              (root_moved ? proto::kPoseFlagRootMoved : 0) | proto::pose_lod_flags(rate) |
                              (interpolated ? proto::kPoseFlagInterpolated : 0));
  const proto::WorldTransform world{{float(frame_.world.x), 0, float(frame_.world.z)}, float(frame_.world.yaw)};
  const unsigned enabled = enabled_kinds_.load(std::memory_order_acquire);
  for (std::size_t k = 0; k < kStreamKinds; ++k) {
    if ((enabled >> k & 1u) == 0) continue;
    PoseStream& s = streams_[k];
    const std::atomic<uint32_t>& takers = interpolated ? s.fill_subscribers : s.subscribers;
    if (takers.load(std::memory_order_relaxed) == 0) continue;
    // CONVENTIONS.md 8: +1 for every tick the avatar's frame is produced, once
    // however many streams carry it.
    if (!produced && !interpolated) ++sequence_;
    produced = true;
    const StreamKind kind = StreamKind(k);
    std::span<const anim::Mat34> matrices;
    if (kind == StreamKind::kMat43Model || kind == StreamKind::kMat43Palette) {
      // Sized for kMaxNodes, and the skeleton's own arrays: cannot fail.
      if (!models_done) (void)anim::LocalToModelJob{.parents = skeleton_->parents, .locals = pose, .models = models}.Run();
      models_done = true;
      if (kind == StreamKind::kMat43Model) {
        for (std::size_t j = 0; j < model_joints.size(); ++j) model_joints[j] = models[skeleton_->joint_nodes[j]];
        matrices = model_joints;
      } else {
        (void)anim::PaletteJob{.models = models, .joint_nodes = skeleton_->joint_nodes,
                               .inverse_binds = skeleton_->inverse_binds, .palette = palette}.Run();
        matrices = palette;
      }
    }
    const proto::PoseHeader h{.avatar_id = id_, .sequence = sequence_, .tick = tick,
                              .clip = live_ ? proto::kLiveClip : uint16_t(frame_.clip), .encoding = encoding_of(kind),
                              .space = space_of(kind), .sample_time = frame_.sample_time, .flags = flags, .world = world};
    auto size = proto::encode_pose(*layout_, h, {pose, matrices}, s.back_buffer());
    if (!size) continue;  // cannot happen with buffers sized by max_pose_bytes
    s.publish(*size, sequence_, interpolated);
    ++frames;
  }
  return frames;
}

std::size_t AvatarSim::update(uint64_t tick, double dt, double period_s, TickScratch& scratch) {
  std::span<const anim::Transform> pose;
  if (ahead_tick_ != 0 && ahead_tick_ == tick) {
    // Sampled for this tick at the last update, and the clock stands here.
    // sample_ahead below copies it to `from` before it samples the next one.
    pose = cold_->fill_poses->ahead;
    frame_ = cold_->fill_poses->ahead_info;
  } else {
    // Ahead of a tick the server skipped: on from there.
    advance(updated_ ? double(tick - clock_tick_) * period_s : dt);
    clock_tick_ = tick;
    pose = evaluate(scratch);
  }
  ahead_tick_ = 0;
  const std::size_t frames = encode(tick, pose, scratch);
  publish_mirrors();
  updated_ = true;
  last_update_tick_ = tick;
  schedule_next_update();
  if (wants_fill()) sample_ahead(pose, period_s, scratch.mixer);
  return frames;
}

StreamSubscriber AvatarSim::subscribe_fill(StreamKind k) {
  enable_fill();
  return StreamSubscriber(stream(k).fill_subscribers);
}

void AvatarSim::enable_fill() {
  if (fill_enabled_.load(std::memory_order_acquire) || relayed_) return;
  auto f = std::make_unique<FillPoses>();
  f->from.resize(skeleton_->node_count());
  f->ahead.resize(skeleton_->node_count());
  cold_->fill_poses = std::move(f);
  fill_enabled_.store(true, std::memory_order_release);
}

bool AvatarSim::has_fill_subscribers() const {
  for (const PoseStream& s : streams_)
    if (s.fill_subscribers.load(std::memory_order_relaxed) > 0) return true;
  return false;
}

bool AvatarSim::wants_fill() const {
  return update_rate_ != 1 && live_ == nullptr && fill_enabled_.load(std::memory_order_acquire) && has_fill_subscribers();
}

// After the exact frame of last_update_tick_: its pose and the mixer's state
// are kept, and the clock moves on to the next update, whose pose is sampled
// now instead of then (the cost of the update moves, it does not double).
void AvatarSim::sample_ahead(std::span<const anim::Transform> pose, double period_s, anim::MixerScratch& scratch) {
  FillPoses& f = *cold_->fill_poses;
  std::copy(pose.begin(), pose.end(), f.from.begin());
  f.from_info = frame_;
  f.from_tick = last_update_tick_;
  f.from_rate = update_rate_;
  f.behind = mixer_.state();
  advance(double(next_update_tick_ - clock_tick_) * period_s);
  clock_tick_ = next_update_tick_;
  f.ahead_info = sample(f.ahead, scratch);
  ahead_tick_ = next_update_tick_;
}

// The mixer back to the exact frame of from_tick, as if nothing had been
// sampled ahead. Its layers are the ones that played then: their clips and
// masks outlive this avatar's commands (additive clips are built once).
void AvatarSim::rewind() {
  FillPoses& f = *cold_->fill_poses;
  std::array<anim::MixerLayer, anim::kMaxMixerSlots> layers;
  for (std::size_t k = 0; k < f.behind.slot_count; ++k) {
    const anim::MixerSlotState& st = f.behind.slots[k];
    layers[k] = {.clip = st.additive ? cold_->additive_clips[std::size_t(st.clip_index)].get() : clip(st.clip_index),
                 .clip_index = st.clip_index,
                 .mask = st.mask_index >= 0 ? std::span<const float>(cold_->masks[std::size_t(st.mask_index)].weights)
                                            : std::span<const float>(),
                 .mask_index = st.mask_index, .additive = st.additive};
  }
  (void)mixer_.restore(f.behind, {layers.data(), f.behind.slot_count});  // its own state(): cannot fail
  world_ = f.from_info.world;
  clock_tick_ = f.from_tick;
  ahead_tick_ = 0;
}

std::size_t AvatarSim::fill(uint64_t tick, TickScratch& scratch) {
  // Past it: the server skipped the update's tick, and due() takes it next.
  if (tick >= ahead_tick_ || !has_fill_subscribers()) return 0;
  const FillPoses& f = *cold_->fill_poses;
  const float u = float(double(tick - f.from_tick) / double(ahead_tick_ - f.from_tick));
  const anim::BlendLayer between[] = {{.transforms = f.from, .weight = 1 - u}, {.transforms = f.ahead, .weight = u}};
  const std::span<anim::Transform> pose = std::span(scratch.locals).first(skeleton_->node_count());
  (void)anim::BlendingJob{.layers = between, .rest_pose = skeleton_->rest_pose, .output = pose}.Run();  // sized for kMaxNodes
  frame_ = f.from_info;
  const anim::PlanarMotion& a = f.from_info.world;
  const anim::PlanarMotion& b = f.ahead_info.world;
  frame_.world = {a.x + (b.x - a.x) * u, a.z + (b.z - a.z) * u, anim::wrap_angle(a.yaw + anim::wrap_angle(b.yaw - a.yaw) * u)};
  return encode_streams(tick, true, f.from_rate, pose, scratch);
}

void AvatarSim::set_update_rate(uint8_t rate) {
  if (!lod_auto() || rate == update_rate_ || !proto::is_lod_rate(rate)) return;
  set_rate(rate);
  // A pose sampled ahead keeps its tick: the new rate schedules from there.
  if (updated_ && ahead_tick_ == 0) schedule_next_update();
}

void AvatarSim::set_rate(uint8_t rate) {
  update_rate_ = rate;
  current_update_rate.store(rate, std::memory_order_relaxed);
}

// The first tick after the last update on this avatar's phase: at most
// update_rate_ ticks later, so a frame's tick step never passes the rate its
// flags name (PROTOCOL.md §6), also right after the rate changed.
void AvatarSim::schedule_next_update() {
  const uint64_t r = update_rate_;
  const uint64_t phase = id_ % r;
  const uint64_t after = last_update_tick_ + 1;
  next_update_tick_ = after + (phase + r - after % r) % r;
}

uint32_t AvatarSim::subscriber_count() const {
  uint32_t n = 0;
  for (const PoseStream& s : streams_) n += s.subscribers.load(std::memory_order_relaxed);
  return n;
}

}  // namespace posecast::server
