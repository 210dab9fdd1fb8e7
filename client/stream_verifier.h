#pragma once
// StreamVerifier: the checks of `posecast-client verify`, fed message by
// message (so tests can feed it recorded or corrupted streams):
//  * sequence continuity (steps of the rate divisor, wrap-aware), server tick
//    cadence (tick steps equal to the divisor, times at most the update rate
//    of a reduced level of detail: skipped ticks show as gaps),
//    within each stream epoch (one per connection, see begin_epoch);
//  * arrival jitter |inter-arrival - period * d| (CONVENTIONS.md 10), mean and p99;
//  * every value finite, quaternions unit length, local matrices decomposable
//    (orthogonal basis once scale is removed) and reproduced by decompose ->
//    recompose;
//  * with a LocalReference, agreement with sampling the same file at each
//    frame's clip and sample time: rotation (deg), translation (mm), matrix
//    elements;
//  * root-moved frames (PROTOCOL.md §6 flags bit 1): the world transform
//    continuous, its horizontal speed between two frames at most
//    max_world_speed_mps, so a walk that snaps back at a loop wrap fails;
//    with a LocalReference the in-place pose is compared with the clip (or
//    the blend) sampled here and made in place the same way;
//  * interpolated frames (PROTOCOL.md §6, a "fill" subscription): the
//    sequence of the exact frame before them, a tick between it and the
//    next; once that next exact frame arrives, each is compared with the
//    interpolation of the two (TRS encodings: rotations nlerped,
//    translations lerped) within twice the --against thresholds (three
//    quantised poses), when the two are the update rate apart (otherwise a
//    `set` or a skipped tick changed the next update: unverified); never
//    with sampling;
//  * blended frames (PROTOCOL.md §6 flags): held, and once the server's
//    `state` reply (§4) is given to check_blended(), compared with the same
//    blend run here by anim::Mixer from the recorded mixer state of their
//    tick, with the same thresholds.
#include <chrono>
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "client/local_reference.h"
#include "client/stream_decoder.h"

namespace posecast::client {

// Negative thresholds mean "derive from the encoding" (see thresholds_for).
struct VerifyThresholds {
  int64_t max_gaps = 0;             // missing frames per avatar
  int64_t max_tick_skips = 0;       // server ticks skipped between frames
  double max_jitter_mean_ms = -1;   // default: a quarter period (x divisor)
  double max_jitter_p99_ms = -1;    // default: one period (x divisor)
  double max_unit_error = 1e-3;     // | |q| - 1 |
  double max_orthogonality = 1e-3;  // |cos| between basis vectors of local matrices
  double max_recompose_error = 1e-4;
  double max_rotation_deg = -1;     // --against; default 0.01 (TRS_Q) / 0.001
  double max_translation_mm = -1;   // --against; default from the TRS_Q bounds / 0.01
  double max_matrix_error = -1;     // --against; default 1e-3 (TRS_Q) / 1e-4
  // Root-moved frames: horizontal speed of the world position between two
  // frames of one avatar. 10 m/s is a sprint; a walk snapping back 1.2 m
  // in one 60 Hz tick moves at 72 m/s.
  double max_world_speed_mps = 10;
};

struct AvatarReport {
  uint32_t id = 0;
  std::string name;
  uint64_t frames = 0;
  int64_t gaps = 0, tick_skips = 0, backwards = 0;
  uint64_t non_finite = 0, decode_errors = 0;
  uint64_t live_frames = 0;  // clip = live (PROTOCOL.md §6): no clip to compare --against with
  uint64_t checked = 0;          // frames compared with sampling their clip
  uint64_t blended_frames = 0;   // flagged blended (§6): its clip alone does not reproduce it
  uint64_t blended_checked = 0;  // blended frames compared with the local blend (check_blended)
  // Blended frames the `state` reply could not explain: older than its
  // history, beyond kMaxHeldBlendedFrames, or no reply was asked for.
  uint64_t blended_unverified = 0;
  uint64_t interpolated_frames = 0;      // flagged interpolated (§6): fill frames between two exact ones
  uint64_t interpolated_checked = 0;     // compared with the interpolation of their exact frames
  uint64_t interpolated_unverified = 0;  // an exact frame around them was lost, or MAT43 (no locals)
  double max_fill_rotation_deg = 0, max_fill_translation_mm = 0;
  uint64_t root_moved_frames = 0;  // flagged root moved (§6): an in-place pose at a world transform
  uint64_t world_jumps = 0;        // consecutive root-moved frames faster than max_world_speed_mps apart
  double max_world_speed_mps = 0;
  double jitter_mean_ms = 0, jitter_p99_ms = 0;
  double max_unit_error = 0, max_orthogonality = 0, max_recompose_error = 0;
  double max_rotation_deg = 0, max_translation_mm = 0, max_matrix_error = 0;
  bool compared = false;  // --against was checked
  bool matches_reference = false;  // the SKELETON matches the --against file (checked once)
  // internal
  struct HeldFrame {
    proto::PoseHeader header;
    std::vector<anim::Transform> locals;
    std::vector<anim::Mat34> palette, joint_models;  // empty when the frame has none
  };
  std::vector<HeldFrame> held;  // blended frames awaiting check_blended
  struct FillFrame {
    uint64_t tick = 0;
    uint32_t sequence = 0;
    uint32_t rate = 1;  // its level of detail's update rate
    std::vector<anim::Transform> locals;
  };
  std::optional<FillFrame> fill_from;  // the last exact TRS frame
  std::vector<FillFrame> fill_pending;  // interpolated frames since, at most kMaxLodRate - 1
  std::optional<proto::PoseHeader> last;
  std::optional<proto::PoseHeader> last_root_moved;  // the previous frame, when it was root moved
  std::chrono::steady_clock::time_point last_arrival{};
  std::vector<double> jitter_ms;
};

struct VerifyReport {
  bool passed = true;
  uint64_t reconnects = 0;  // stream epochs after the first (--reconnect)
  std::vector<std::string> failures;
  std::vector<AvatarReport> avatars;
  nlohmann::json to_json() const;
  std::string to_text() const;
};

// Blended frames held per avatar for check_blended (about 1 KiB each for the demo).
inline constexpr std::size_t kMaxHeldBlendedFrames = 4096;
// Ticks the local mixer may be advanced from a recorded state to a frame's.
inline constexpr uint64_t kMaxReplayTicks = 10'000'000;

class StreamVerifier {
 public:
  StreamVerifier(int tick_hz, uint32_t divisor, VerifyThresholds thresholds, LocalReference* reference = nullptr)
      : hz_(tick_hz), divisor_(divisor), thresholds_(thresholds), reference_(reference) {}

  // Returns the decoded frame's avatar id when the message was a POSE frame.
  std::optional<uint32_t> on_message(const Message& m, std::chrono::steady_clock::time_point arrival);
  uint64_t frames(uint32_t avatar) const;
  std::size_t avatar_count() const { return reports_.size(); }
  VerifyReport finish(std::size_t expected_frames) const;
  // Avatars with held blended frames: the ones to ask `state` about.
  std::vector<uint32_t> avatars_with_blended_frames() const;
  // Compares every held blended frame with the local blend from the `state`
  // reply (PROTOCOL.md §4) and releases them. A reply that is not a `state`
  // reply or is malformed (it is the network's input) is an error, reported
  // by finish() as a failure; frames it does not cover count as unverified.
  void check_blended(const nlohmann::json& state_reply);
  // Starts a new window of jitter samples (watch reports per second and would
  // otherwise keep every sample of a long session).
  void clear_jitter_samples();
  // The connection was replaced (--reconnect): a new stream epoch. Sequence,
  // tick and arrival expectations restart with each avatar's next frame, the
  // avatars' SKELETONs are expected again, and frame counts carry on.
  void begin_epoch();
  StreamDecoder& decoder() { return decoder_; }

 private:
  void check_frame(AvatarReport& r, const DecodedFrame& f, std::chrono::steady_clock::time_point arrival);
  void check_fill(AvatarReport& r, const proto::PoseHeader& h, std::span<const anim::Transform> locals);
  void compare(AvatarReport& r, const proto::PoseHeader& h, std::span<const anim::Transform> locals,
               std::span<const anim::Mat34> palette, std::span<const anim::Mat34> joint_models, const anim::SkeletonPose& ref);
  tl::expected<void, std::string> check_blended_avatar(AvatarReport& r, const nlohmann::json& entry, double tick_seconds);
  VerifyThresholds thresholds_for(const AvatarReport& r) const;

  int hz_;
  uint32_t divisor_;
  VerifyThresholds thresholds_;
  LocalReference* reference_;
  StreamDecoder decoder_;
  std::map<uint32_t, AvatarReport> reports_;
  std::map<uint32_t, proto::Encoding> encodings_;
  std::vector<std::string> stream_errors_;
  uint64_t reconnects_ = 0;
};

}  // namespace posecast::client
