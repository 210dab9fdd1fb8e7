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
// reproduce it. Root moved: the avatar plays with root motion (in place or
// applied); the pose is in place (the root's horizontal translation and yaw
// removed, anim/root_motion.h) and a world transform block follows the
// header. Interpolated (bit 4): a fill frame of a reduced level of detail,
// between two exact frames (PROTOCOL.md §6 "Interpolated frames"); it
// repeats the sequence of the exact frame before it. Bits 5-15 are reserved
// and must be 0.
inline constexpr uint16_t kPoseFlagBlended = 0x0001;
inline constexpr uint16_t kPoseFlagRootMoved = 0x0002;
inline constexpr uint16_t kPoseFlagInterpolated = 0x0010;

// Bits 2-3: log2 of the avatar's update rate when the frame was produced
// (0: every tick, 1: every 2nd, 2: every 4th; 3 is reserved): the frame's
// tick step from the avatar's previous frame is at most that rate
// (PROTOCOL.md §6 "Level of detail").
inline constexpr uint16_t kPoseFlagLodShift = 2;
inline constexpr uint16_t kPoseFlagLodMask = 0x000C;
inline constexpr uint16_t kMaxPoseLodLog2 = 2;
inline constexpr uint16_t kKnownPoseFlags = kPoseFlagBlended | kPoseFlagRootMoved | kPoseFlagLodMask | kPoseFlagInterpolated;
constexpr uint32_t pose_lod_rate(uint16_t flags) { return 1u << ((flags & kPoseFlagLodMask) >> kPoseFlagLodShift); }
constexpr uint16_t pose_lod_flags(uint32_t rate) {
  return uint16_t((rate >= 4 ? 2 : rate >= 2 ? 1 : 0) << kPoseFlagLodShift);
}
// Whether flags hold only known bits and a defined lod value.
constexpr bool pose_flags_valid(uint16_t flags) {
  return (flags & ~kKnownPoseFlags) == 0 && ((flags & kPoseFlagLodMask) >> kPoseFlagLodShift) <= kMaxPoseLodLog2;
}

// The world transform block of a root-moved frame: f32 x, y, z, then f32 yaw
// about +Y in radians, |yaw| <= pi (as an f32: 3.14159274).
inline constexpr std::size_t kWorldTransformBytes = 16;
inline constexpr float kMaxWorldYaw = 3.14159265358979323846f;

// Where the avatar stands: the in-place pose is drawn at
// T(translation) * Ry(yaw) (Ry turns +Z towards +X for yaw > 0).
struct WorldTransform {
  anim::Vec3 translation{};
  float yaw = 0;
  bool operator==(const WorldTransform& o) const {
    return translation.x == o.translation.x && translation.y == o.translation.y && translation.z == o.translation.z &&
           yaw == o.yaw;
  }
};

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
  WorldTransform world{};  // on the wire only with kPoseFlagRootMoved; else identity

  bool root_moved() const { return (flags & kPoseFlagRootMoved) != 0; }
  bool interpolated() const { return (flags & kPoseFlagInterpolated) != 0; }
  // Body bytes before the payload: the header, and the world block when root moved.
  std::size_t payload_offset() const { return kPoseHeaderBytes + (root_moved() ? kWorldTransformBytes : 0); }
};

struct PoseLayout {
  uint16_t node_count = 0, joint_count = 0, clip_count = 0;
  QuantizationInfo quantization;
  std::vector<anim::Vec3> rest_translations;  // per node

  static PoseLayout from(const SkeletonMessage& m);
  uint16_t entry_count(Space s) const { return s == Space::kLocal ? node_count : joint_count; }
};
// Whether two layouts encode and decode every pose alike: the same counts,
// quantization and rest translations, bit for bit.
bool same_layout(const PoseLayout& a, const PoseLayout& b);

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

// Largest message (header + body) for a layout and encoding, world block
// included: size buffers with it.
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
