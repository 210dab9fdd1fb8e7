#include "server/peer.h"

#include <fmt/format.h>

#include "proto/control.h"
#include "proto/framing.h"

namespace posecast::server {

void Peer::send_json(const nlohmann::json& reply) {
  std::string text = reply.dump();
  if (text.size() > proto::kMaxReplyBytes) {
    // Never drop a reply silently: the client learns what went wrong.
    text = proto::make_error(reply.contains("id") ? std::optional<int64_t>(reply["id"].get<int64_t>()) : std::nullopt,
                             "reply_too_large",
                             fmt::format("the \"{}\" reply would be {} bytes (limit {})", reply.value("type", ""),
                                         text.size(), proto::kMaxReplyBytes))
               .dump();
  }
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::kHeaderBytes + text.size());
  (void)proto::encode_control(text, *bytes, proto::kMaxReplyBytes);  // sized above: cannot fail
  queue(std::move(bytes), true);
}

void Peer::send_bytes(SubscriptionSet::Bytes bytes) { queue(std::move(bytes), false); }

void Peer::queue(SubscriptionSet::Bytes bytes, bool is_reply) {
  if (closed()) return;
  if (auto why = subscriptions_.queue(std::move(bytes), is_reply)) return close(*why);
  start_write();
}

}  // namespace posecast::server
