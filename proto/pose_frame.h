#pragma once
// POSE frames: one avatar's pose at one server tick, in one encoding and space.
// PoseLayout is what both ends know from the SKELETON message; the encoder
// writes into a caller's buffer (no allocation) and the decoder into the
// caller's spans.
#include <span>
#include <vector>

#include "anim/math.h"
#include "proto/result.h"
#include "proto/skeleton_message.h"

namespace posecast::proto {

inline constexpr std::size_t kPoseHeaderBytes = 28;  // body bytes before the payload

// POSE clip value of a live frame (PROTOCOL.md §6): the pose came from a live
// source (a VMC sender), not from sampling a clip; sample_time is 0.
inline constexpr uint16_t kLiveClip = 0xFFFF;
static_assert(kLiveClip >= kMaxClips, "a live frame's clip must not be a clip index");

// POSE flags (PROTOCOL.md §6). Blended: the pose is a blend of layers (a
// crossfade, layers, masks or an additive layer), so `clip` and `sample_time`
// name only its dominant layer and sampling that clip alone does not
// reproduce it. The other bits are reserved and must be 0.
inline constexpr uint16_t kPoseFlagBlended = 0x0001;
// Bits 2-3: log2 of the avatar's update rate when the frame was produced
// (0: every tick, 1: every 2nd, 2: every 4th; 3 is reserved): the frame's
// tick step from the avatar's previous frame is at most that rate
// (PROTOCOL.md §6 "Level of detail"). Bit 1 is left to root motion (issue 13
// item 3, developed beside this).
inline constexpr uint16_t kPoseFlagLodShift = 2;
inline constexpr uint16_t kPoseFlagLodMask = 0x000C;
inline constexpr uint16_t kMaxPoseLodLog2 = 2;
inline constexpr uint16_t kKnownPoseFlags = kPoseFlagBlended | kPoseFlagLodMask;
constexpr uint32_t pose_lod_rate(uint16_t flags) { return 1u << ((flags & kPoseFlagLodMask) >> kPoseFlagLodShift); }
constexpr uint16_t pose_lod_flags(uint32_t rate) {
  return uint16_t((rate >= 4 ? 2 : rate >= 2 ? 1 : 0) << kPoseFlagLodShift);
}
// Whether flags hold only known bits and a defined lod value.
constexpr bool pose_flags_valid(uint16_t flags) {
  return (flags & ~kKnownPoseFlags) == 0 && ((flags & kPoseFlagLodMask) >> kPoseFlagLodShift) <= kMaxPoseLodLog2;
}

struct PoseHeader {
  uint32_t avatar_id = 0;
  uint32_t sequence = 0;  // per avatar, +1 per produced frame, wraps
  uint64_t tick = 0;      // server tick
  uint16_t clip = 0;      // index into the SKELETON's clips
  Encoding encoding = Encoding::kTrsQ;
  Space space = Space::kLocal;
  float sample_time = 0;  // clip-local seconds
  uint16_t count = 0;     // entries: nodes (local) or joints (model, palette)
  uint16_t flags = 0;     // kPoseFlag*
};

struct PoseLayout {
  uint16_t node_count = 0, joint_count = 0, clip_count = 0;
  QuantizationInfo quantization;
  std::vector<anim::Vec3> rest_translations;  // per node

  static PoseLayout from(const SkeletonMessage& m);
  uint16_t entry_count(Space s) const { return s == Space::kLocal ? node_count : joint_count; }
};

// Encoder input: locals per node for TRS encodings and MAT43 local; matrices
// per entry (model or palette, joints only) for MAT43 model/palette.
struct PoseInput {
  std::span<const anim::Transform> locals;
  std::span<const anim::Mat34> matrices;
};

// Decoder output: locals are filled for TRS encodings, matrices for MAT43.
struct PoseOutput {
  std::span<anim::Transform> locals;
  std::span<anim::Mat34> matrices;
};

// Largest message (header + body) for a layout and encoding: size buffers with it.
std::size_t max_pose_bytes(const PoseLayout& layout, Encoding e);
// Writes the whole message (framing header + body); returns its size.
Result<std::size_t> encode_pose(const PoseLayout& layout, const PoseHeader& h, const PoseInput& in,
                                std::span<std::byte> out);
Result<PoseHeader> decode_pose_header(std::span<const std::byte> body);
Result<PoseHeader> decode_pose(const PoseLayout& layout, std::span<const std::byte> body, const PoseOutput& out);

// CONVENTIONS.md 8: sequence numbers compare within half their range.
inline bool sequence_newer(uint32_t a, uint32_t b) { return a != b && uint32_t(a - b) < 0x80000000u; }
inline int64_t sequence_delta(uint32_t newer, uint32_t older) { return int32_t(newer - older); }

}  // namespace posecast::proto
