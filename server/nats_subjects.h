#pragma once
// NATS subjects and payloads of a posecast scene (PROTOCOL.md §13). Pure
// functions, no libnats: the publisher, the relay and the tests share them.
//   posecast.SCENE.AVATAR.ENCODING   one POSE message (framed, as on TCP)
//   posecast.SCENE.AVATAR.describe   request/reply: the avatar's description
//   posecast.SCENE.AVATAR.joined     notice: a publisher starts publishing it (start, add, reload)
//   posecast.SCENE.AVATAR.left       notice: a publisher stops publishing it (remove)
//   posecast.SCENE.servers           request/reply: who publishes what
// A subject token is 1..kMaxSubjectToken bytes of [A-Za-z0-9_-]: no '.', no
// wildcard, no space, so a name can never address another subject.
#include <cstddef>
#include <cstdint>
#include <optional>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <tl/expected.hpp>

#include "proto/skeleton_message.h"
#include "server/avatar_sim.h"

namespace posecast::server {

inline constexpr std::string_view kSubjectRoot = "posecast";
inline constexpr std::size_t kMaxSubjectToken = 128;
// A describe reply holds its JSON and one SKELETON: both far below this.
inline constexpr std::size_t kMaxDescribeJsonBytes = 16u << 10;
// A whole subject: root, scene and avatar tokens, the longest fourth token, dots, NUL.
inline constexpr std::size_t kMaxSubjectBytes = 8 + 1 + 2 * (kMaxSubjectToken + 1) + 17 + 1;
// A joined/left notice: its JSON names a server (at most 255 bytes) and a few numbers.
inline constexpr std::size_t kMaxNoticeBytes = 512;
inline constexpr std::string_view kJoinedToken = "joined", kLeftToken = "left";

bool is_subject_token(std::string_view s);
// The ENCODING token of a stream kind: TRS_Q, TRS_F32, MAT43_F32_local,
// MAT43_F32_model, MAT43_F32_palette.
std::string_view subject_token(StreamKind k);
std::optional<StreamKind> parse_subject_token(std::string_view token);

std::string frame_subject(std::string_view scene, std::string_view avatar, StreamKind k);
std::string describe_subject(std::string_view scene, std::string_view avatar);
std::string servers_subject(std::string_view scene);
std::string notice_subject(std::string_view scene, std::string_view avatar, std::string_view notice);

// posecast.SCENE.AVATAR.ENCODING split into its tokens; nothing if the
// subject has another shape.
struct FrameSubject {
  std::string_view scene, avatar, encoding;
};
std::optional<FrameSubject> split_frame_subject(std::string_view subject);

// The describe reply: u32 LE json_bytes, that many bytes of JSON
// {"server": name, "server_id": hex, "generation": n, "avatar": name, "hz": n, "encodings": [tokens]},
// then the SKELETON message (8-byte framing header and body) as a
// subscribing client receives it.
struct AvatarDescription {
  std::string server;
  std::string server_id;
  // Which of the publisher's avatars of this name: one more for each it
  // starts publishing (start-up, add_avatar, reload). With server_id it
  // names one avatar instance: an edge that sees another re-describes.
  uint32_t generation = 0;
  std::string avatar;
  int hz = 0;
  std::vector<StreamKind> kinds;
  proto::SkeletonMessage skeleton;
};
std::vector<std::byte> encode_description(const AvatarDescription& d, std::span<const std::byte> skeleton_message);
// Every length, field and the SKELETON checked; the error says which.
tl::expected<AvatarDescription, std::string> decode_description(std::span<const std::byte> payload);

// A joined or left notice: JSON {"server": name, "server_id": hex, "generation": n}
// of the avatar instance it is about, at most kMaxNoticeBytes.
struct AvatarNotice {
  std::string server;
  std::string server_id;
  uint32_t generation = 0;
};
std::string encode_notice(const AvatarNotice& n);
tl::expected<AvatarNotice, std::string> decode_notice(std::span<const std::byte> payload);

}  // namespace posecast::server
