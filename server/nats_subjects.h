#pragma once
// NATS subjects and payloads of a posecast scene (PROTOCOL.md §13). Pure
// functions, no libnats: the publisher, the relay and the tests share them.
//   posecast.SCENE.AVATAR.ENCODING   one POSE message (framed, as on TCP)
//   posecast.SCENE.AVATAR.describe   request/reply: the avatar's description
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

bool is_subject_token(std::string_view s);
// The ENCODING token of a stream kind: TRS_Q, TRS_F32, MAT43_F32_local,
// MAT43_F32_model, MAT43_F32_palette.
std::string_view subject_token(StreamKind k);
std::optional<StreamKind> parse_subject_token(std::string_view token);

std::string frame_subject(std::string_view scene, std::string_view avatar, StreamKind k);
std::string describe_subject(std::string_view scene, std::string_view avatar);
std::string servers_subject(std::string_view scene);

// posecast.SCENE.AVATAR.ENCODING split into its tokens; nothing if the
// subject has another shape.
struct FrameSubject {
  std::string_view scene, avatar, encoding;
};
std::optional<FrameSubject> split_frame_subject(std::string_view subject);

// The describe reply: u32 LE json_bytes, that many bytes of JSON
// {"server": name, "server_id": hex, "avatar": name, "hz": n, "encodings": [tokens]},
// then the SKELETON message (8-byte framing header and body) as a
// subscribing client receives it.
struct AvatarDescription {
  std::string server;
  std::string server_id;
  std::string avatar;
  int hz = 0;
  std::vector<StreamKind> kinds;
  proto::SkeletonMessage skeleton;
};
std::vector<std::byte> encode_description(const AvatarDescription& d, std::span<const std::byte> skeleton_message);
// Every length, field and the SKELETON checked; the error says which.
tl::expected<AvatarDescription, std::string> decode_description(std::span<const std::byte> payload);

}  // namespace posecast::server
