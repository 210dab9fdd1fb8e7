#pragma once
// AvatarSim: one avatar's playback state and outgoing streams (its pose,
// model space and palette are the tick's, in a TickScratch, except a live
// avatar's pose). Everything is sized before the tick runs it (at creation;
// the fill poses by the I/O thread before the first fill subscriber, a live
// pose by set_live_source); advance/evaluate/encode run on the tick thread
// and never allocate. Fields the I/O thread reads are either
// immutable after construction or atomics.
#include <array>
#include <atomic>
#include <memory>
#include <span>
#include <string>
#include <vector>

#include "anim/clip.h"
#include "anim/gltf_import.h"
#include "anim/limits.h"
#include "anim/math.h"
#include "anim/mixer.h"
#include "anim/playback.h"
#include "proto/pose_frame.h"
#include "server/command_queue.h"
#include "server/live_pose.h"
#include "server/mixer_state_history.h"
#include "server/pose_stream.h"
#include "server/scene.h"
#include "server/shared_frame.h"
#include "server/slot_pool.h"

namespace posecast::server {

// The five (encoding, space) combinations CONVENTIONS.md 9 allows.
enum class StreamKind : uint8_t { kMat43Local, kMat43Model, kMat43Palette, kTrsF32, kTrsQ };
inline constexpr std::size_t kStreamKinds = 5;
StreamKind stream_kind(proto::Encoding e, proto::Space s);
proto::Encoding encoding_of(StreamKind k);
proto::Space space_of(StreamKind k);

// What one thread's tick holds for the avatars it runs one after another
// (TickWorkers keeps one per worker), sized for anim::kMaxNodes: the mixer's
// layer samples, a played avatar's pose, its model space and its palette.
// Only the avatar's own encode (and its fill's copy) in the same tick reads
// the last three, so no avatar keeps them: a tick of many avatars writes one
// copy that stays in cache instead of one per avatar that memory takes back
// (BENCHMARKS.md "Bytes touched per avatar per tick").
struct TickScratch {
  anim::MixerScratch mixer{anim::kMaxNodes};
  std::vector<anim::Transform> locals = std::vector<anim::Transform>(anim::kMaxNodes);  // per node
  std::vector<anim::Mat34> models = std::vector<anim::Mat34>(anim::kMaxNodes);        // per node
  std::vector<anim::Mat34> model_joints = std::vector<anim::Mat34>(anim::kMaxNodes);  // the joints' models, for model-space frames
  std::vector<anim::Mat34> palette = std::vector<anim::Mat34>(anim::kMaxNodes);       // per joint
};

// The object itself is what the tick reads and writes, 1.7 KB; the
// rest of the avatar (names, spec, clip names, masks, the mixer-state
// history, what the fan-out keeps) is a separate Cold object it points to.
// AvatarSims are allocated from one SlotPool, so a scene's or a fleet's lie
// side by side in the order they were made: the tick's state of all avatars
// in one array, which a tick streams (BENCHMARKS.md "Avatar state
// contiguous").
class AvatarSim final {
 public:
  // like: an avatar whose layout this one shares when they are the same
  // (proto::same_layout: instances of one skin), so that a fleet of them
  // reads one copy of the rest translations every tick instead of one each.
  AvatarSim(uint32_t id, const LoadedAvatar& loaded, const AvatarSim* like = nullptr);
  // A relayed avatar (PROTOCOL.md §13): no file, no playback; its frames come
  // whole from another server, for the kinds `kinds` (each stream enabled
  // here). Its SKELETON is `skeleton` with this server's id. The clip
  // accessors (find_clip, clip, additive_clip, skeleton) are for simulated
  // avatars only: callers check relayed() first.
  AvatarSim(uint32_t id, proto::SkeletonMessage skeleton, std::span<const StreamKind> kinds, std::string relay_server);
  AvatarSim(const AvatarSim&) = delete;
  AvatarSim& operator=(const AvatarSim&) = delete;
  ~AvatarSim();
  static void* operator new(std::size_t bytes);
  static void operator delete(void* p) noexcept;
  // Where `new AvatarSim` takes its storage (tests look at it).
  static SlotPool& pool();

  // Tick thread.
  void apply(const AvatarCommand& c);
  // This tick's work for the avatar; returns the frames encoded. Level of
  // detail (PROTOCOL.md §4): an avatar at update rate r is advanced,
  // evaluated and encoded on the ticks t with t % r == id % r (phases spread
  // by id, so rate-r avatars share their cost across r ticks), and on the
  // tick a command is applied; on its other ticks it costs nothing, unless
  // a stream has fill subscribers (below). An update advances it by the
  // periods (`period_s` each) since its last one, or by `dt`, the tick
  // loop's own step, before its first.
  std::size_t run_tick(uint64_t tick, double dt, double period_s, TickScratch& scratch) {
    if (due(tick)) return update(tick, dt, period_s, scratch);
    return ahead_tick_ != 0 ? fill(tick, scratch) : 0;
  }
  bool due(uint64_t tick) const { return tick >= next_update_tick_; }
  // Clocks, fades and ramps by dt; with root motion "apply", the root
  // motion of that step composed onto the world transform (no allocation).
  void advance(double dt);
  // Before the tick starts: the avatar's pose comes from `source` from now on
  // (its clip is no longer played; frames are flagged live, PROTOCOL.md §6).
  void set_live_source(LivePoseSource* source);
  // Fill (PROTOCOL.md §6 "Interpolated frames"): subscribers that need a
  // frame on every tick (subscribe "fill", VMC output) count themselves in a
  // stream's PoseStream::fill_subscribers. While one does and the avatar
  // runs below every tick, each update also samples the pose of the next
  // update ahead, and the ticks between get frames of those streams
  // interpolated between the two exact poses (anim::BlendingJob at weights
  // 1 - u, u: translations and scales lerped, rotations nlerped). I/O
  // thread: one fill subscriber of stream `k`; the first allocates the two
  // poses, before the count the tick reads.
  StreamSubscriber subscribe_fill(StreamKind k);
  // Tick thread: the rate from the next update on (1, 2 or 4); a rate that
  // the policy fixes, or a live avatar's (always 1), is kept.
  void set_update_rate(uint8_t rate);
  uint8_t update_rate() const { return update_rate_; }
  // Where due(), update_rate() and lod_auto() read (for a prefetch).
  const void* schedule_state() const { return &next_update_tick_; }
  // Whether the tick budget chooses this avatar's rate (lod "auto", not live).
  bool lod_auto() const { return lod_policy_ == proto::kLodAuto && live_ == nullptr; }
  // Subscribers over all its streams (relaxed: a hint for the budget's order).
  uint32_t subscriber_count() const;
  int32_t priority() const { return priority_; }

  // Immutable after construction (any thread).
  uint32_t id() const { return id_; }
  const std::string& name() const { return cold_->name; }
  const std::string& source() const { return cold_->source; }
  // What it was loaded from (reload reads it again); empty for a relayed avatar.
  const AvatarSpec& spec() const { return cold_->spec; }
  const std::shared_ptr<const std::vector<std::byte>>& skeleton_message() const { return cold_->skeleton_message; }
  const std::vector<std::string>& clip_names() const { return cold_->clip_names; }
  // Clip by name, else by decimal index (anim::find_clip); -1 if neither.
  // Made from the same asset and skin as `loaded` (whose layout, then, is this one's).
  bool instance_of(const LoadedAvatar& loaded) const {
    return cold_->asset == loaded.asset && cold_->spec.skin == loaded.spec.skin;
  }
  int find_clip(const std::string& name_or_index) const { return anim::find_clip(*cold_->asset, name_or_index); }
  std::size_t clip_count() const { return cold_->clips->size(); }
  // The clip played for index i (< clip_count(), or 0 for a file without clips).
  const anim::Clip* clip(int i) const { return cold_->clips->empty() ? &cold_->rest_clip : &(*cold_->clips)[i]; }
  // Named masks (scene "masks"; the demo avatar's built-in ones): index or -1.
  int find_mask(const std::string& name) const;
  const std::vector<NamedMask>& masks() const { return cold_->masks; }

  // I/O thread only. Clip i (< clip_count()) made additive against its own first frame (as
  // ozz's additive builder does), built on the first request and kept for the
  // avatar's life, so the pointer a command carries stays valid.
  const anim::Clip* additive_clip(int i);
  // The mixer states that produced this avatar's frames (`state` reply).
  MixerStateHistory& mixer_history() { return cold_->mixer_history; }
  const MixerStateHistory& mixer_history() const { return cold_->mixer_history; }
  // I/O thread. A stream's frames as the fan-out shares them among its
  // subscribers (made at first use), and the newest taken this fan-out round
  // per stream, or nullptr when nothing new was published.
  const std::shared_ptr<SharedFrames>& io_frames(StreamKind k);
  // The fan-out writes io_latest every round, in the cold object, which the
  // tick writes only for a command (the mixer-state record).
  std::array<const SharedFrame*, kStreamKinds>& io_latest() { return cold_->io_latest; }
  const std::array<const SharedFrame*, kStreamKinds>& io_latest() const { return cold_->io_latest; }
  // I/O thread: bit k set once stream k is enabled (enable_stream). The
  // fan-out's copy of enabled_kinds_, on io_latest's line: it looks at the
  // enabled streams only, not at each of the five streams' lines, nor at the
  // line the tick writes.
  unsigned io_enabled_kinds() const { return cold_->io_enabled_kinds; }

  // Held by a VMC input, whose port keeps a pointer to it from start-up on:
  // remove_avatar and reload refuse it. (The VMC output, the NATS publisher
  // and the others that keep state per avatar follow scene changes instead:
  // SceneObserver.)
  bool pinned() const { return cold_->pinned; }
  void pin() { cold_->pinned = true; }
  // The layers of the last accepted `set` that named any, for `list`.
  AvatarCommand& requested_layers() { return cold_->requested_layers; }
  const AvatarCommand& requested_layers() const { return cold_->requested_layers; }
  std::size_t joint_count() const { return layout_->joint_count; }
  bool relayed() const { return relayed_; }
  const std::string& relay_server() const { return cold_->relay_server; }
  // Whether frames of this kind exist: every kind for a simulated avatar.
  bool carries(StreamKind k) const { return !relayed_ || cold_->relayed_kinds[std::size_t(k)]; }
  // A relayed avatar whose publisher has sent nothing for kRelayStale.
  std::atomic<bool>& relay_stale() { return cold_->relay_stale; }
  const std::atomic<bool>& relay_stale() const { return cold_->relay_stale; }
  std::size_t max_frame_bytes(StreamKind k) const;
  const anim::Skeleton& skeleton() const { return *skeleton_; }
  const proto::PoseLayout& layout() const { return *layout_; }
  PoseStream& stream(StreamKind k) { return streams_[std::size_t(k)]; }
  // I/O thread, before the stream's first subscriber: its buffers, sized by
  // max_frame_bytes(k), and the tick encodes it from then on. Returns it.
  PoseStream& enable_stream(StreamKind k);

  // Tick thread, for the avatar it will update next: starts fetching the
  // lines of this object that an update reads (prefetch_tick_state: the
  // block below, the enabled streams, the mixer's state and first
  // slot) and then, once those are in, the lines they point to
  // (prefetch_tick_buffers: the frame buffers those streams encode into, the
  // playing slots, which a crossfade moves off the first, and their sampling
  // cursors). In a tick of more avatars than the cache holds, an update then
  // finds its lines in cache instead of waiting for them one by one
  // (BENCHMARKS.md "Avatar state in tick order").
  void prefetch_tick_state() const;
  void prefetch_tick_buffers() const;

 private:
  // What a frame says besides its pose (PROTOCOL.md §6): the dominant
  // layer's clip and sample time, whether it is blended, the world transform.
  struct FrameInfo {
    int clip = 0;
    float sample_time = 0;
    bool blended = false;
    anim::PlanarMotion world;
  };
  struct FillPoses {
    std::vector<anim::Transform> from, ahead;  // per node
    FrameInfo from_info, ahead_info;
    uint64_t from_tick = 0;
    uint8_t from_rate = 1;  // the exact frame's update rate, which its interpolated frames carry
    anim::MixerState behind;  // the mixer at from_tick (the world transform then is from_info.world)
  };
  // Read when the avatar is made, listed, changed or subscribed to, and by
  // the fan-out; the tick only for commands, live poses, fill and a changed
  // mixer's record.
  struct Cold {
    std::string name, source;
    AvatarSpec spec;
    std::string relay_server;
    std::array<bool, kStreamKinds> relayed_kinds{};
    std::shared_ptr<const anim::GltfAsset> asset;
    const std::vector<anim::Clip>* clips = nullptr;
    anim::Clip rest_clip;  // used when the file has no animation
    std::vector<std::string> clip_names;
    std::vector<NamedMask> masks;
    std::vector<std::unique_ptr<const anim::Clip>> additive_clips;  // per clip, I/O thread
    std::shared_ptr<const std::vector<std::byte>> skeleton_message;
    std::array<std::shared_ptr<SharedFrames>, kStreamKinds> io_frames;
    // The fan-out's line, written every round by the I/O thread: a line of
    // its own, and the mixer history the tick writes starts the next.
    alignas(64) std::array<const SharedFrame*, kStreamKinds> io_latest{};
    uint8_t io_enabled_kinds = 0;
    alignas(64) MixerStateHistory mixer_history;
    AvatarCommand requested_layers;
    bool pinned = false;
    std::atomic<bool> relay_stale{false};
    // Per node: a live avatar's pose, which each received pose updates in part
    // (sized by set_live_source; a played avatar's pose is in the TickScratch).
    std::vector<anim::Transform> live_locals;
    int64_t live_received_ns = 0;
    std::unique_ptr<FillPoses> fill_poses;
  };

  // From here to mixer_, what a tick reads and writes, in this order, so
  // that a plain clip update touches a few adjacent lines of the avatar
  // (prefetched whole, from its start) and nothing of the cold state (fill,
  // live poses and commands do). First, on a line of its own, what the tick
  // only reads, set before it runs the avatar: the fan-out reads the cold
  // state's address there every round, and finds the line in its cache
  // instead of taking it from the tick's core.
  const std::unique_ptr<Cold> cold_;
  const anim::Skeleton* skeleton_ = nullptr;
  std::shared_ptr<const proto::PoseLayout> layout_;  // immutable, maybe shared with other avatars
  LivePoseSource* live_ = nullptr;  // set_live_source, before the tick starts
  uint32_t id_;
  int32_t priority_ = 0;  // spec().priority, which the tick budget reads of every avatar
  int root_node_ = -1;  // the node root motion reads (-1: no joint, root motion does nothing)
  bool relayed_ = false;

 public:
  // Mirrors of the playback state for `list` (relaxed; tick thread writes).
  // The next line: the tick writes from here on.
  alignas(64) std::atomic<int> current_clip{0};  // the dominant layer's (PROTOCOL.md §6)
  std::atomic<bool> current_blended{false};
  std::atomic<double> current_rate{1};
  std::atomic<bool> current_paused{false};
  std::atomic<LiveState> live_state{LiveState::kClip};
  std::atomic<anim::RootMotionMode> current_root_motion{anim::RootMotionMode::kOff};
  // The world transform frames carry (PROTOCOL.md §6), for `list`: written
  // by the tick, each field on its own (a reader may mix two ticks' fields).
  std::array<std::atomic<float>, 4> current_world{};  // x, y, z, yaw
  // The lod policy (proto::kLodAuto or 1, 2, 4) and the rate it runs at, for `list`.
  std::atomic<uint8_t> current_lod{proto::kLodAuto};
  std::atomic<uint8_t> current_update_rate{1};

 private:
  // Level of detail (tick thread).
  uint8_t lod_policy_ = proto::kLodAuto;
  uint8_t update_rate_ = 1;
  bool updated_ = false;  // once it has been updated by a tick
  // Bit k: stream k is enabled (enable_stream). Beside next_update_tick_, so
  // the tick finds which streams to look at in the line it reads anyway, and
  // looks at no other stream of the five (each its own ~100 bytes).
  std::atomic<uint8_t> enabled_kinds_{0};
  uint64_t last_update_tick_ = 0, next_update_tick_ = 0;
  uint32_t sequence_ = 0;
  bool mixer_changed_ = true;  // record the state at the next encode(): the first tick's, then each command's
  std::atomic<bool> fill_enabled_{false};  // the I/O thread allocates fill_poses_, then sets it
  // The tick the mixer's clock stands at (its last advance).
  uint64_t clock_tick_ = 0;
  // Fill state (enable_fill). Between the exact frames of from_tick and
  // ahead_tick_ (0: nothing sampled ahead, no fill), the mixer stands at
  // ahead_tick_; a command in between rewinds it to `behind` first, so that
  // it shows in its own tick's frame as without fill.
  uint64_t ahead_tick_ = 0;
  // Root motion (anim/root_motion.h): the mode and the world transform it
  // integrates in double (y stays 0: the motion is horizontal).
  anim::RootMotionMode root_motion_ = anim::RootMotionMode::kOff;
  anim::PlanarMotion world_;
  FrameInfo frame_;  // of the pose this tick encodes
  std::array<PoseStream, kStreamKinds> streams_;
  anim::Mixer mixer_;  // last: its state and first slot lead the slots it seldom uses

  void set_root_motion(anim::RootMotionMode mode);
  void play(const AvatarCommand& c);
  // The mixer's pose into `out`, made in place for root motion.
  FrameInfo sample(std::span<anim::Transform> out, anim::MixerScratch& scratch);
  void enable_fill();
  bool has_fill_subscribers() const;
  bool wants_fill() const;
  void sample_ahead(std::span<const anim::Transform> pose, double period_s, anim::MixerScratch& scratch);
  void rewind();
  std::size_t fill(uint64_t tick, TickScratch& scratch);
  // This update's pose: sampled into scratch.locals, or a live avatar's.
  std::span<const anim::Transform> evaluate(TickScratch& scratch);
  // Encodes every stream that has subscribers; returns frames encoded. First
  // records the mixer's state in mixer_history when this tick changed it
  // (an applied command, or the first tick).
  std::size_t encode(uint64_t tick, std::span<const anim::Transform> pose, TickScratch& scratch);
  // Model space and the palette of `pose` are computed into `scratch` only
  // for the matrix streams that take the frame.
  std::size_t encode_streams(uint64_t tick, bool interpolated, uint8_t rate, std::span<const anim::Transform> pose,
                             TickScratch& scratch);
  void publish_mirrors();
  std::size_t update(uint64_t tick, double dt, double period_s, TickScratch& scratch);
  void schedule_next_update();
  void set_rate(uint8_t rate);  // update_rate_ and current_update_rate together
  void evaluate_live();
};

}  // namespace posecast::server
