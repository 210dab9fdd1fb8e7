#include "server/avatar_sim.h"

#include <chrono>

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

AvatarSim::AvatarSim(uint32_t id, const LoadedAvatar& loaded)
    : id_(id), name_(loaded.spec.name), source_(loaded.source), spec_(loaded.spec), asset_(loaded.asset) {
  const anim::SkinAsset& skin = asset_->skins[loaded.spec.skin];
  skeleton_ = &skin.skeleton;
  clips_ = &skin.clips;
  if (clips_->empty()) {
    rest_clip_ = anim::build_rest_clip(skeleton_->rest_pose);
  }
  clip_names_ = asset_->clip_names;
  masks_ = loaded.masks;
  additive_clips_.resize(clips_->size());
  clip_ = loaded.clip;
  mixer_ = anim::Mixer(skeleton_->node_count(), skeleton_->rest_pose);
  mixer_.set_wrap(loaded.spec.wrap);
  requested_layers.layer_count = 1;
  requested_layers.layers[0] = {.clip = clip(clip_), .clip_index = clip_};
  play(requested_layers);
  mixer_.set_time(loaded.spec.phase);
  mixer_.set_rate(loaded.spec.rate, 0);
  current_clip = clip_;
  current_rate = loaded.spec.rate;
  root_node_ = anim::root_motion_node(*skeleton_);
  set_root_motion(loaded.spec.root_motion);
  lod_policy_ = loaded.spec.lod;
  set_rate(lod_policy_ == proto::kLodAuto ? 1 : lod_policy_);
  current_lod = lod_policy_;
  pose_ = anim::SkeletonPose(*skeleton_);
  model_joints_.resize(skeleton_->joint_count());
  const proto::SkeletonMessage msg = proto::describe_avatar(skin, clip_names_, id_, name_, source_);
  layout_ = proto::PoseLayout::from(msg);
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(msg));
  bytes->resize(proto::encode(msg, *bytes).value_or(0));
  skeleton_message_ = std::move(bytes);
  anim::MixerScratch scratch(skeleton_->node_count());  // at load: the first pose before any tick
  evaluate(scratch);
}

AvatarSim::AvatarSim(uint32_t id, proto::SkeletonMessage skeleton, std::span<const StreamKind> kinds, std::string relay_server)
    : id_(id), name_(skeleton.avatar_name), source_(skeleton.source), relayed_(true), relay_server_(std::move(relay_server)),
      asset_(nullptr), skeleton_(nullptr), clips_(nullptr) {
  for (const proto::ClipInfo& c : skeleton.clips) clip_names_.push_back(c.name);
  skeleton.avatar_id = id_;
  layout_ = proto::PoseLayout::from(skeleton);
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(skeleton));
  bytes->resize(proto::encode(skeleton, *bytes).value_or(0));
  skeleton_message_ = std::move(bytes);
  for (const StreamKind k : kinds) {
    relayed_kinds_[std::size_t(k)] = true;
    streams_[std::size_t(k)].enable(max_frame_bytes(k));
  }
}

std::size_t AvatarSim::max_frame_bytes(StreamKind k) const {
  return proto::max_pose_bytes(layout_, encoding_of(k));
}

int AvatarSim::find_mask(const std::string& name) const {
  for (std::size_t i = 0; i < masks_.size(); ++i)
    if (masks_[i].name == name) return int(i);
  return -1;
}

const anim::Clip* AvatarSim::additive_clip(int i) {
  auto& built = additive_clips_[i];
  if (!built) {
    const anim::Clip& c = (*clips_)[i];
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
                 .mask = l.mask >= 0 ? std::span<const float>(masks_[l.mask].weights) : std::span<const float>(),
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
  current_world[0].store(float(world_.x), std::memory_order_relaxed);
  current_world[2].store(float(world_.z), std::memory_order_relaxed);
  current_world[3].store(float(world_.yaw), std::memory_order_relaxed);
}

void AvatarSim::apply(const AvatarCommand& c) {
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
  for (std::size_t n = 0; n < pose_.locals.size(); ++n) pose_.locals[n] = skeleton_->rest_pose[n];
  sample_time_ = 0;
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
      anim::Transform& top = pose_.locals[rig.root_chain.front()];
      top.translation = p->root.translation;
      top.rotation = p->root.rotation;
      for (std::size_t k = 1; k < rig.root_chain.size(); ++k) {
        pose_.locals[rig.root_chain[k]].translation = {};
        pose_.locals[rig.root_chain[k]].rotation = {};
      }
    }
    for (std::size_t i = 0; i < rig.bones.size(); ++i) {
      if (!p->received[i]) continue;
      const vmc::VmcBone& b = rig.bones[i];
      anim::Transform wanted = p->bones[i];
      if (i != 0) wanted.translation = skeleton_->rest_pose[b.node].translation;
      if (b.chain.size() > 1) {
        anim::Transform between;
        for (std::size_t k = 0; k + 1 < b.chain.size(); ++k) between = vmc::compose(between, pose_.locals[b.chain[k]]);
        wanted = vmc::compose(inverse_rigid(between), wanted);
      }
      anim::Transform& local = pose_.locals[b.node];
      local.translation = wanted.translation;
      local.rotation = wanted.rotation;
    }
    live_received_ns_ = p->received_ns;
  }
  const int64_t now = std::chrono::duration_cast<std::chrono::nanoseconds>(
                          std::chrono::steady_clock::now().time_since_epoch()).count();
  if (live_received_ns_ != 0)
    live_state.store(now - live_received_ns_ > kLiveStaleNs ? LiveState::kStale : LiveState::kLive,
                     std::memory_order_relaxed);
  update_models();
}

void AvatarSim::update_models() {
  const anim::LocalToModelJob l2m{.parents = skeleton_->parents, .locals = pose_.locals, .models = pose_.models};
  const anim::PaletteJob palette{.models = pose_.models, .joint_nodes = skeleton_->joint_nodes,
                                 .inverse_binds = skeleton_->inverse_binds, .palette = pose_.palette};
  (void)(l2m.Run() && palette.Run());  // sized at creation: cannot fail
}

void AvatarSim::evaluate(anim::MixerScratch& scratch) {
  if (live_ != nullptr) return evaluate_live();
  (void)mixer_.evaluate(pose_.locals, scratch);  // sized at creation (scratch: by the caller): cannot fail
  if (root_motion_ != anim::RootMotionMode::kOff && root_node_ >= 0)
    pose_.locals[std::size_t(root_node_)] = anim::make_in_place(pose_.locals[std::size_t(root_node_)]);
  clip_ = mixer_.dominant_clip();
  sample_time_ = mixer_.dominant_time();
  blended_ = mixer_.blended();
  current_clip.store(clip_, std::memory_order_relaxed);
  current_blended.store(blended_, std::memory_order_relaxed);
  current_rate.store(mixer_.rate(), std::memory_order_relaxed);
  update_models();
}

std::size_t AvatarSim::encode(uint64_t tick) {
  if (mixer_changed_ && !live_ && !relayed_) mixer_history.record(tick, mixer_.state());
  mixer_changed_ = false;
  std::size_t frames = 0;
  bool produced = false;
  const bool root_moved = !live_ && root_motion_ != anim::RootMotionMode::kOff && root_node_ >= 0;
  const auto flags = uint16_t((!live_ && blended_ ? proto::kPoseFlagBlended : 0) | (root_moved ? proto::kPoseFlagRootMoved : 0) |
                              proto::pose_lod_flags(update_rate_));
  const proto::WorldTransform world{{float(world_.x), 0, float(world_.z)}, float(world_.yaw)};
  for (std::size_t k = 0; k < kStreamKinds; ++k) {
    PoseStream& s = streams_[k];
    if (s.subscribers.load(std::memory_order_relaxed) == 0 || !s.enabled()) continue;
    // CONVENTIONS.md 8: +1 for every tick the avatar's frame is produced, once
    // however many streams carry it.
    if (!produced) ++sequence_, produced = true;
    const StreamKind kind = StreamKind(k);
    if (kind == StreamKind::kMat43Model)
      for (std::size_t j = 0; j < model_joints_.size(); ++j) model_joints_[j] = pose_.models[skeleton_->joint_nodes[j]];
    const proto::PoseHeader h{.avatar_id = id_, .sequence = sequence_, .tick = tick, .clip = live_ ? proto::kLiveClip : uint16_t(clip_),
                              .encoding = encoding_of(kind), .space = space_of(kind), .sample_time = sample_time_,
                              .flags = flags, .world = world};
    const proto::PoseInput in{pose_.locals, kind == StreamKind::kMat43Model ? std::span<const anim::Mat34>(model_joints_)
                                                                           : std::span<const anim::Mat34>(pose_.palette)};
    auto size = proto::encode_pose(layout_, h, in, s.back_buffer());
    if (!size) continue;  // cannot happen with buffers sized by max_pose_bytes
    s.publish(*size, sequence_);
    ++frames;
  }
  return frames;
}

std::size_t AvatarSim::update(uint64_t tick, double dt, double period_s, anim::MixerScratch& scratch) {
  advance(updated_ ? double(tick - last_update_tick_) * period_s : dt);
  evaluate(scratch);
  const std::size_t frames = encode(tick);
  updated_ = true;
  last_update_tick_ = tick;
  schedule_next_update();
  return frames;
}

void AvatarSim::set_update_rate(uint8_t rate) {
  if (!lod_auto() || rate == update_rate_ || !proto::is_lod_rate(rate)) return;
  set_rate(rate);
  if (updated_) schedule_next_update();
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
