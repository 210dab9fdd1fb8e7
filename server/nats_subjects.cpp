#include "server/nats_subjects.h"

#include <cstring>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "proto/framing.h"

namespace posecast::server {

bool is_subject_token(std::string_view s) {
  if (s.empty() || s.size() > kMaxSubjectToken) return false;
  for (const char c : s)
    if (!((c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '_' || c == '-'))
      return false;
  return true;
}

std::string_view subject_token(StreamKind k) {
  switch (k) {
    case StreamKind::kMat43Local: return "MAT43_F32_local";
    case StreamKind::kMat43Model: return "MAT43_F32_model";
    case StreamKind::kMat43Palette: return "MAT43_F32_palette";
    case StreamKind::kTrsF32: return "TRS_F32";
    case StreamKind::kTrsQ: return "TRS_Q";
  }
  return "TRS_Q";
}

std::optional<StreamKind> parse_subject_token(std::string_view token) {
  for (std::size_t k = 0; k < kStreamKinds; ++k)
    if (subject_token(StreamKind(k)) == token) return StreamKind(k);
  return std::nullopt;
}

std::string frame_subject(std::string_view scene, std::string_view avatar, StreamKind k) {
  return fmt::format("{}.{}.{}.{}", kSubjectRoot, scene, avatar, subject_token(k));
}

std::string describe_subject(std::string_view scene, std::string_view avatar) {
  return fmt::format("{}.{}.{}.describe", kSubjectRoot, scene, avatar);
}

std::string servers_subject(std::string_view scene) { return fmt::format("{}.{}.servers", kSubjectRoot, scene); }

std::string notice_subject(std::string_view scene, std::string_view avatar, std::string_view notice) {
  return fmt::format("{}.{}.{}.{}", kSubjectRoot, scene, avatar, notice);
}

namespace {

// A u32 field of a parsed JSON object; false if missing or out of range.
bool u32_field(const nlohmann::json& j, const char* key, uint32_t& out) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_number_unsigned()) return false;
  const auto v = it->get<uint64_t>();
  if (v > UINT32_MAX) return false;
  out = uint32_t(v);
  return true;
}

bool str8_field(const nlohmann::json& j, const char* key, std::string& out) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_string()) return false;
  out = it->get<std::string>();
  return proto::is_str8(out);
}

}  // namespace

std::optional<FrameSubject> split_frame_subject(std::string_view subject) {
  std::string_view parts[4];
  std::size_t n = 0;
  while (n < 4) {
    const std::size_t dot = subject.find('.');
    parts[n++] = subject.substr(0, dot);
    if (dot == std::string_view::npos) {
      subject = {};
      break;
    }
    subject.remove_prefix(dot + 1);
    if (n == 4) return std::nullopt;  // a fifth token
  }
  if (n != 4 || parts[0] != kSubjectRoot) return std::nullopt;
  for (const auto& p : parts)
    if (!is_subject_token(p)) return std::nullopt;
  return FrameSubject{parts[1], parts[2], parts[3]};
}

std::vector<std::byte> encode_description(const AvatarDescription& d, std::span<const std::byte> skeleton_message) {
  nlohmann::json j = {{"server", d.server}, {"server_id", d.server_id}, {"generation", d.generation}, {"avatar", d.avatar}, {"hz", d.hz}};
  j["encodings"] = nlohmann::json::array();
  for (const StreamKind k : d.kinds) j["encodings"].push_back(subject_token(k));
  const std::string text = j.dump();
  std::vector<std::byte> out(4 + text.size() + skeleton_message.size());
  const auto n = uint32_t(text.size());
  for (int i = 0; i < 4; ++i) out[i] = std::byte(uint8_t(n >> (8 * i)));
  std::memcpy(out.data() + 4, text.data(), text.size());
  std::memcpy(out.data() + 4 + text.size(), skeleton_message.data(), skeleton_message.size());
  return out;
}

tl::expected<AvatarDescription, std::string> decode_description(std::span<const std::byte> payload) {
  using tl::unexpected;
  if (payload.size() < 4) return unexpected(std::string("describe reply: truncated length"));
  uint32_t n = 0;
  for (int i = 0; i < 4; ++i) n |= uint32_t(uint8_t(payload[i])) << (8 * i);
  if (n > kMaxDescribeJsonBytes) return unexpected(fmt::format("describe reply: JSON of {} bytes (limit {})", n, kMaxDescribeJsonBytes));
  if (payload.size() - 4 < n) return unexpected(std::string("describe reply: truncated JSON"));
  const std::string_view text(reinterpret_cast<const char*>(payload.data() + 4), n);
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  if (!j.is_object()) return unexpected(std::string("describe reply: not a JSON object"));
  AvatarDescription d;
  if (!str8_field(j, "server", d.server) || !str8_field(j, "server_id", d.server_id) || !str8_field(j, "avatar", d.avatar))
    return unexpected(std::string("describe reply: server, server_id and avatar must be strings"));
  if (!u32_field(j, "generation", d.generation)) return unexpected(std::string("describe reply: generation must be a u32"));
  if (const auto it = j.find("hz"); it != j.end() && it->is_number_integer()) d.hz = it->get<int>();
  const auto enc = j.find("encodings");
  if (enc == j.end() || !enc->is_array() || enc->size() > kStreamKinds)
    return unexpected(std::string("describe reply: encodings must be an array of at most 5 names"));
  for (const auto& e : *enc) {
    const auto k = e.is_string() ? parse_subject_token(e.get<std::string>()) : std::nullopt;
    if (!k) return unexpected(std::string("describe reply: unknown encoding"));
    d.kinds.push_back(*k);
  }
  const auto message = payload.subspan(4 + n);
  const auto split = proto::split_message(message);
  if (!split || split->header.type != proto::MessageType::kSkeleton || split->total != message.size())
    return unexpected(std::string("describe reply: no SKELETON message (alone) after the JSON"));
  if (auto r = proto::decode(split->body, d.skeleton); !r)
    return unexpected(fmt::format("describe reply: SKELETON: {}", proto::to_string(r.error())));
  if (d.skeleton.avatar_name != d.avatar) return unexpected(std::string("describe reply: SKELETON names another avatar"));
  return d;
}

std::string encode_notice(const AvatarNotice& n) {
  return nlohmann::json{{"server", n.server}, {"server_id", n.server_id}, {"generation", n.generation}}.dump();
}

tl::expected<AvatarNotice, std::string> decode_notice(std::span<const std::byte> payload) {
  using tl::unexpected;
  if (payload.size() > kMaxNoticeBytes) return unexpected(fmt::format("notice: {} bytes (limit {})", payload.size(), kMaxNoticeBytes));
  const std::string_view text(reinterpret_cast<const char*>(payload.data()), payload.size());
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, /*allow_exceptions=*/false);
  AvatarNotice n;
  if (!j.is_object() || !str8_field(j, "server", n.server) || !str8_field(j, "server_id", n.server_id) ||
      !u32_field(j, "generation", n.generation))
    return unexpected(std::string("notice: not {\"server\": string, \"server_id\": string, \"generation\": u32}"));
  return n;
}

}  // namespace posecast::server
