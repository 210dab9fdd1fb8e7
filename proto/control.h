#pragma once
// CONTROL messages: JSON text (UTF-8) in a frame. Requests from the client are
// parsed into typed values; unknown fields are ignored, wrong types are
// errors; nothing throws out of these functions. PROTOCOL.md lists each
// request, reply and error code.
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <nlohmann/json.hpp>

#include "anim/limits.h"
#include "anim/root_motion.h"
#include "proto/result.h"

namespace posecast::proto {

enum class RequestType { kList, kSubscribe, kUnsubscribe, kSet, kStats, kState, kAddAvatar, kRemoveAvatar, kReload };

inline constexpr uint32_t kMaxRateDivisor = 240;
// Request ids: the integers every JSON implementation holds exactly
// (JavaScript's safe integers, |id| <= 2^53 - 1), so an echoed id is the same.
inline constexpr int64_t kMaxRequestId = (int64_t(1) << 53) - 1;
// Avatar ids are u32 on the wire (SKELETON, POSE), clip indices u16.
inline constexpr int64_t kMaxAvatarId = UINT32_MAX;
inline constexpr int64_t kMaxClipIndex = UINT16_MAX;
inline constexpr std::size_t kMaxSelectorNames = 4096;
// Objects and arrays nested in one CONTROL message, the top-level object
// being depth 1. Requests need 2 ({"avatars":[...]}); the limit leaves room
// for fields a later version adds while keeping the stack any JSON step
// (copy, dump, compare) uses per message small.
inline constexpr std::size_t kMaxJsonDepth = 32;
// `set`: layers per request (the server's mixer holds twice as many slots, so
// a crossfade keeps the old ones), crossfade and rate-ramp lengths, and a
// layer's weight (weights are relative: they are normalised per joint).
inline constexpr std::size_t kMaxLayers = anim::kMaxBlendLayers;
inline constexpr double kMaxFadeSeconds = 60;
inline constexpr double kMaxRampSeconds = 60;
inline constexpr double kMaxLayerWeight = 1000;
// add_avatar: a name (remove_avatar and reload name it too) and a file path
// relative to the server's --assets folder.
inline constexpr std::size_t kMaxAvatarNameBytes = 128;
inline constexpr std::size_t kMaxAssetPathBytes = 1024;

// Avatars by name or decimal id; `all` for "*".
struct AvatarSelector {
  bool all = false;
  std::vector<std::string> names;
};

// One entry of `set`'s "layers".
struct LayerRequest {
  std::string clip;  // name or index
  double weight = 1;
  std::optional<std::string> mask;  // a mask the avatar defines; none: every joint
  bool additive = false;            // the clip made additive against its first frame
};

// `set`'s "lod": "auto" (the tick budget chooses the rate) as a value.
inline constexpr uint8_t kLodAuto = 0;
// Update rates an avatar runs at: every tick, every 2nd, every 4th.
inline constexpr uint8_t kMaxLodRate = 4;
constexpr bool is_lod_rate(uint64_t r) { return r == 1 || r == 2 || r == 4; }
// An avatar's "priority" range (scene file, add_avatar; higher is degraded later).
inline constexpr int64_t kMaxLodPriority = 1000000;

struct ControlRequest {
  RequestType type = RequestType::kList;
  std::optional<int64_t> id;  // echoed in the reply; |id| <= kMaxRequestId
  // subscribe / unsubscribe / state
  AvatarSelector avatars{true, {}};
  Encoding encoding = Encoding::kTrsQ;
  Space space = Space::kLocal;
  uint32_t rate_divisor = 1;
  bool resend_skeleton = false;  // also for avatars already subscribed
  bool udp = false;              // frames as UDP datagrams (PROTOCOL.md §12), TRS_Q only
  bool fill = false;             // interpolated frames on the ticks a reduced level of detail skips (§6), not UDP
  // list
  uint32_t offset = 0;  // first avatar of the page
  // set
  std::string avatar;
  std::optional<std::string> clip;  // name or index; one layer at weight 1
  std::optional<std::vector<LayerRequest>> layers;  // instead of clip: up to kMaxLayers
  std::optional<double> fade;  // seconds: crossfade to clip / layers (0..kMaxFadeSeconds)
  std::optional<double> rate;
  std::optional<double> ramp;  // seconds for rate to reach its new value (0..kMaxRampSeconds)
  std::optional<bool> paused;
  std::optional<double> seek;  // seconds, clip-local
  std::optional<anim::RootMotionMode> root_motion;  // "off", "in_place", "apply" (PROTOCOL.md §6)
  // The avatar's update-rate policy (PROTOCOL.md §4 "Level of detail"):
  // kLodAuto, or a fixed rate 1, 2 or 4 (an update every that many ticks).
  std::optional<uint8_t> lod;  // also add_avatar's
  std::optional<int32_t> priority;  // add_avatar: -kMaxLodPriority..kMaxLodPriority
  // add_avatar (name, then file or builtin), remove_avatar and reload (name)
  std::string name;
  std::optional<std::string> file;     // relative to --assets
  std::optional<std::string> builtin;  // "demo"
  // stats
  bool reset = false;  // restart the "since_reset" tick statistics
};

// Why a request was refused, for its error reply: which field was wrong, and
// the request's id when it had a valid one (the error echoes it).
struct RequestFailure {
  std::string why;
  std::optional<int64_t> id;
};
Result<ControlRequest> parse_request(std::string_view text, RequestFailure* failure = nullptr);
std::string to_json_text(const ControlRequest& r);

// Replies (server -> client) and their parse.
nlohmann::json make_error(std::optional<int64_t> id, std::string_view code, std::string_view message);
nlohmann::json make_reply(std::string_view type, std::optional<int64_t> id);
// A reply object with a string "type" (up to kMaxReplyBytes); anything else is kBadJson / kBadField.
Result<nlohmann::json> parse_reply(std::string_view text);

// Frames JSON text as a CONTROL message (header + text). Requests are limited
// to kMaxControlBytes; the server passes kMaxReplyBytes for its replies.
Result<std::size_t> encode_control(std::string_view text, std::span<std::byte> out,
                                   std::size_t max_text_bytes = kMaxControlBytes);
std::string_view control_text(std::span<const std::byte> body);

}  // namespace posecast::proto
