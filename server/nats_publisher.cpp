#include "server/nats_publisher.h"

#include <nats/nats.h>

#include <cstring>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "server/nats_subjects.h"

namespace posecast::server {

namespace {

using Clock = std::chrono::steady_clock;

// Replies to `servers` from the scene's other publishers within the survey
// window; an avatar of ours that one of them holds is a duplicate.
tl::expected<void, std::string> refuse_duplicates(natsConnection* nc, const std::string& scene,
                                                  const std::string& own_name,
                                                  const std::unordered_map<std::string, std::vector<std::byte>>& own) {
  natsInbox* inbox = nullptr;
  natsSubscription* sub = nullptr;
  natsStatus s = natsInbox_Create(&inbox);
  if (s == NATS_OK) s = natsConnection_SubscribeSync(&sub, nc, inbox);
  if (s == NATS_OK) s = natsConnection_PublishRequest(nc, servers_subject(scene).c_str(), inbox, nullptr, 0);
  if (s == NATS_OK) s = natsConnection_Flush(nc);
  std::string duplicate;
  const auto until = Clock::now() + kPublisherSurvey;
  while (s == NATS_OK && duplicate.empty()) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now()).count();
    if (left <= 0) break;
    natsMsg* msg = nullptr;
    if (natsSubscription_NextMsg(&msg, sub, left) != NATS_OK) break;
    const std::string_view text(natsMsg_GetData(msg), std::size_t(natsMsg_GetDataLength(msg)));
    const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
    natsMsg_Destroy(msg);
    if (!j.is_object() || !j.contains("server") || !j["server"].is_string() || !j.contains("avatars") || !j["avatars"].is_array())
      continue;  // not a posecast publisher's reply: nothing to compare
    for (const auto& a : j["avatars"])
      if (a.is_string() && own.contains(a.get<std::string>())) {
        duplicate = fmt::format("avatar \"{}\" of scene \"{}\" is already published by server \"{}\"; server \"{}\" refuses to publish it",
                                a.get<std::string>(), scene, j["server"].get<std::string>(), own_name);
        break;
      }
  }
  natsSubscription_Destroy(sub);
  natsInbox_Destroy(inbox);
  if (!duplicate.empty()) return tl::unexpected(duplicate);
  return {};
}

}  // namespace

tl::expected<void, std::string> NatsPublisher::open(NatsLink& link, const NatsPublishOptions& o) {
  if (!is_subject_token(o.scene)) return tl::unexpected(fmt::format("scene \"{}\": not a NATS subject token ([A-Za-z0-9_-], 1..{} bytes)", o.scene, kMaxSubjectToken));
  if (o.kinds.empty()) return tl::unexpected(std::string("no encoding to publish"));
  link_ = &link;
  scene_ = o.scene;
  nlohmann::json names = nlohmann::json::array();
  std::size_t max_bytes = 0;
  for (auto& ap : avatars_) {
    AvatarSim& a = *ap;
    a.pinned = true;  // channels_ keep its address
    if (!is_subject_token(a.name()))
      return tl::unexpected(fmt::format("avatar \"{}\": its name cannot be a NATS subject token ([A-Za-z0-9_-], 1..{} bytes)", a.name(), kMaxSubjectToken));
    AvatarDescription d{.server = o.server_name, .server_id = fmt::format("{:016x}", o.server_id), .avatar = a.name(), .hz = o.hz, .kinds = o.kinds, .skeleton = {}};
    descriptions_[a.name()] = encode_description(d, *a.skeleton_message());
    names.push_back(a.name());
    for (const StreamKind k : o.kinds) {
      channels_.push_back({.avatar = &a, .kind = k, .subject = frame_subject(o.scene, a.name(), k), .subscriber = {}});
      max_bytes = std::max(max_bytes, a.max_frame_bytes(k));
    }
  }
  servers_reply_ = nlohmann::json{{"server", o.server_name}, {"server_id", fmt::format("{:016x}", o.server_id)}, {"avatars", names}}.dump();
  natsConnection* nc = link.connection();
  if (link.connected())
    if (auto r = refuse_duplicates(nc, o.scene, o.server_name, descriptions_); !r) return r;
  natsStatus s = natsConnection_Subscribe(&requests_, nc, fmt::format("{}.{}.*.describe", kSubjectRoot, o.scene).c_str(), on_request, this);
  natsSubscription* servers = nullptr;
  if (s == NATS_OK) s = natsConnection_Subscribe(&servers, nc, servers_subject(o.scene).c_str(), on_request, this);
  if (s != NATS_OK) return tl::unexpected(fmt::format("NATS subscribe: {}", natsStatus_GetText(s)));
  servers_ = servers;
  // A round trip: the NATS server has our subscriptions before open()
  // returns, so a publisher started next finds this one in its survey.
  if (link.connected()) (void)natsConnection_FlushTimeout(nc, 1000);
  ring_.resize(std::clamp<std::size_t>(channels_.size() * kPublishRingTicks, 16, kMaxPublishRingSlots));
  for (Slot& slot : ring_) slot.bytes = std::make_unique<std::byte[]>(max_bytes);
  ring_bytes_ = max_bytes;
  thread_ = std::thread([this] { run(); });
  // Subscribed last, once nothing can fail: from now on the tick encodes them.
  for (Channel& c : channels_) {
    PoseStream& stream = c.avatar->stream(c.kind);
    stream.enable(c.avatar->max_frame_bytes(c.kind));
    c.subscriber = StreamSubscriber(stream);
  }
  return {};
}

void NatsPublisher::on_request(natsConnection* nc, natsSubscription*, natsMsg* msg, void* closure) {
  auto& self = *static_cast<NatsPublisher*>(closure);
  const char* reply = natsMsg_GetReply(msg);
  const std::string_view subject = natsMsg_GetSubject(msg);
  if (reply && *reply) {
    if (subject.ends_with(".servers")) {
      natsConnection_Publish(nc, reply, self.servers_reply_.data(), int(self.servers_reply_.size()));
    } else {
      // posecast.SCENE.AVATAR.describe: the third token names the avatar.
      std::string_view rest = subject.substr(kSubjectRoot.size() + 1 + self.scene_.size() + 1);
      rest.remove_suffix(std::string_view(".describe").size());
      if (const auto it = self.descriptions_.find(std::string(rest)); it != self.descriptions_.end())
        natsConnection_Publish(nc, reply, it->second.data(), int(it->second.size()));
    }
  }
  natsMsg_Destroy(msg);
}

void NatsPublisher::on_fanout() {
  if (!is_open()) return;
  bool pushed = false;
  uint64_t tail = tail_.load(std::memory_order_relaxed);
  for (uint32_t i = 0; i < channels_.size(); ++i) {
    const Channel& c = channels_[i];
    const PoseStream::Slot* frame = c.avatar->io_latest[std::size_t(c.kind)];
    if (frame == nullptr) continue;
    if (tail - head_.load(std::memory_order_acquire) == ring_.size()) {
      stats_.nats_queue_full.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
    Slot& slot = ring_[tail % ring_.size()];
    slot.channel = i;
    slot.size = uint32_t(std::min(frame->size, ring_bytes_));  // sized by max_frame_bytes: never cut
    std::memcpy(slot.bytes.get(), frame->bytes.get(), slot.size);
    tail_.store(++tail, std::memory_order_release);
    pushed = true;
  }
  if (pushed) {
    wake_.fetch_add(1, std::memory_order_release);
    wake_.notify_one();
  }
}

void NatsPublisher::run() {
  uint64_t head = head_.load(std::memory_order_relaxed);
  for (;;) {
    const uint32_t seen = wake_.load(std::memory_order_acquire);
    const uint64_t tail = tail_.load(std::memory_order_acquire);
    for (; head != tail; head_.store(++head, std::memory_order_release)) {
      const Slot& slot = ring_[head % ring_.size()];
      // Frames queued while the link is down would arrive stale: drop them.
      if (!link_->connected()) {
        stats_.nats_disconnected_drops.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      if (natsConnection_Publish(link_->connection(), channels_[slot.channel].subject.c_str(), slot.bytes.get(), int(slot.size)) != NATS_OK) {
        stats_.nats_disconnected_drops.fetch_add(1, std::memory_order_relaxed);
        continue;
      }
      stats_.nats_published.fetch_add(1, std::memory_order_relaxed);
      stats_.nats_published_bytes.fetch_add(slot.size, std::memory_order_relaxed);
    }
    if (stopping_.load(std::memory_order_acquire)) return;
    wake_.wait(seen, std::memory_order_acquire);  // returns at once if a push came after `seen`
  }
}

void NatsPublisher::close() {
  for (Channel& c : channels_) c.subscriber.reset();
  close_subscription(requests_);
  close_subscription(servers_);
  if (!thread_.joinable()) return;
  stopping_.store(true, std::memory_order_release);
  wake_.fetch_add(1, std::memory_order_release);
  wake_.notify_one();
  thread_.join();
}

}  // namespace posecast::server
