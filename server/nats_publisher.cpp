#include "server/nats_publisher.h"

#include <nats/nats.h>

#include <algorithm>
#include <cstring>
#include <tuple>

#include <fmt/format.h>
#include <nlohmann/json.hpp>

#include "server/log.h"
#include "server/scene_editor.h"

namespace posecast::server {

namespace {

using Clock = std::chrono::steady_clock;

}  // namespace

std::optional<NatsPublisher::Rival> NatsPublisher::parse_rival(std::string_view text) {
  const nlohmann::json j = nlohmann::json::parse(text, nullptr, false);
  if (!j.is_object() || !j.contains("server") || !j["server"].is_string() || !j.contains("avatars") || !j["avatars"].is_array())
    return std::nullopt;  // not a posecast publisher's: nothing to compare
  Rival r;
  r.server = j["server"].get<std::string>();
  if (const auto it = j.find("server_id"); it != j.end() && it->is_string()) r.server_id = it->get<std::string>();
  if (const auto it = j.find("started_us"); it != j.end() && it->is_number_unsigned()) r.started_us = it->get<uint64_t>();
  if (const auto it = j.find("surveying"); it != j.end() && it->is_boolean()) r.surveying = it->get<bool>();
  for (const auto& a : j["avatars"])
    if (a.is_string()) r.avatars.push_back(a.get<std::string>());
  return r;
}

std::string NatsPublisher::contest(const Rival& other) const {
  if (other.server_id == server_id_hex_) return {};  // our own request
  const auto dup = std::find_if(other.avatars.begin(), other.avatars.end(), [&](const std::string& n) { return descriptions_.contains(n); });
  if (dup == other.avatars.end()) return {};
  // A publisher past its survey holds its names. Two still surveying both see
  // the same two (start, id) pairs, so exactly one of them gives way.
  const bool give_way =
      !other.surveying || std::tie(started_us_, server_id_hex_) > std::tie(other.started_us, other.server_id);
  if (!give_way) return {};
  return fmt::format("avatar \"{}\" of scene \"{}\" is already published by server \"{}\"; server \"{}\" refuses to publish it",
                     *dup, options_.scene, other.server, options_.server_name);
}

std::string NatsPublisher::self_json(bool surveying) const {
  nlohmann::json names = nlohmann::json::array();
  for (const auto& [name, bytes] : descriptions_) names.push_back(name);
  return nlohmann::json{{"server", options_.server_name}, {"server_id", server_id_hex_}, {"started_us", started_us_},
                        {"surveying", surveying}, {"avatars", std::move(names)}}
      .dump();
}

void NatsPublisher::rebuild_servers_reply() { servers_reply_ = self_json(surveying_); }

// Replies to our `servers` request within the survey window (the rivals'
// requests are weighed in on_request); a rival we must give way to is the error.
tl::expected<void, std::string> NatsPublisher::survey(natsConnection* nc) {
  natsInbox* inbox = nullptr;
  natsSubscription* sub = nullptr;
  std::string request;
  {
    std::lock_guard lock(replies_mutex_);
    request = self_json(true);
  }
  natsStatus s = natsInbox_Create(&inbox);
  if (s == NATS_OK) s = natsConnection_SubscribeSync(&sub, nc, inbox);
  if (s == NATS_OK) s = natsConnection_PublishRequest(nc, servers_subject(options_.scene).c_str(), inbox, request.data(), int(request.size()));
  if (s == NATS_OK) s = natsConnection_Flush(nc);
  std::string duplicate;
  const auto until = Clock::now() + kPublisherSurvey;
  while (s == NATS_OK && duplicate.empty()) {
    const auto left = std::chrono::duration_cast<std::chrono::milliseconds>(until - Clock::now()).count();
    if (left <= 0) break;
    natsMsg* msg = nullptr;
    if (natsSubscription_NextMsg(&msg, sub, left) != NATS_OK) break;
    const auto rival = parse_rival({natsMsg_GetData(msg), std::size_t(natsMsg_GetDataLength(msg))});
    natsMsg_Destroy(msg);
    if (!rival) continue;
    std::lock_guard lock(replies_mutex_);
    duplicate = contest(*rival);
  }
  natsSubscription_Destroy(sub);
  natsInbox_Destroy(inbox);
  if (!duplicate.empty()) return tl::unexpected(duplicate);
  return {};
}

tl::expected<void, std::string> NatsPublisher::open(NatsLink& link, const NatsPublishOptions& o) {
  if (!is_subject_token(o.scene)) return tl::unexpected(fmt::format("scene \"{}\": not a NATS subject token ([A-Za-z0-9_-], 1..{} bytes)", o.scene, kMaxSubjectToken));
  if (o.kinds.empty()) return tl::unexpected(std::string("no encoding to publish"));
  if (!proto::is_str8(o.server_name)) return tl::unexpected(fmt::format("NATS name: at most {} bytes of UTF-8", proto::kMaxStringBytes));
  std::size_t max_bytes = kMaxNoticeBytes;
  for (const auto& a : avatars_) {
    if (!is_subject_token(a->name()))
      return tl::unexpected(fmt::format("avatar \"{}\": its name cannot be a NATS subject token ([A-Za-z0-9_-], 1..{} bytes)", a->name(), kMaxSubjectToken));
    for (const StreamKind k : o.kinds) max_bytes = std::max(max_bytes, a->max_frame_bytes(k));
  }
  link_ = &link;
  options_ = o;
  server_id_hex_ = fmt::format("{:016x}", o.server_id);
  started_us_ = uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(std::chrono::system_clock::now().time_since_epoch()).count());
  // Slots for the avatars there may be, each sized for the largest frame of
  // the start-up avatars; a larger avatar added later grows the slots it uses.
  ring_.resize(std::clamp<std::size_t>((avatars_.size() + kMaxAddedAvatars) * o.kinds.size() * kPublishRingTicks, 16, kMaxPublishRingSlots));
  for (Slot& slot : ring_) slot.bytes = std::make_unique<std::byte[]>(slot.capacity = max_bytes);
  {
    std::lock_guard lock(replies_mutex_);
    surveying_ = true;
  }
  // The tick does not run yet: subscribing the streams now costs it nothing.
  for (auto& a : avatars_)
    if (a) publish_avatar(*a);
  {
    std::lock_guard lock(replies_mutex_);
    rebuild_servers_reply();
  }
  natsConnection* nc = link.connection();
  // Answering `servers` before asking: a publisher that starts while we
  // survey finds us, and its request tells us about it (contest()).
  natsStatus s = natsConnection_Subscribe(&requests_, nc, fmt::format("{}.{}.*.describe", kSubjectRoot, o.scene).c_str(), on_request, this);
  natsSubscription* servers = nullptr;
  if (s == NATS_OK) s = natsConnection_Subscribe(&servers, nc, servers_subject(o.scene).c_str(), on_request, this);
  if (s != NATS_OK) {
    close();
    return tl::unexpected(fmt::format("NATS subscribe: {}", natsStatus_GetText(s)));
  }
  servers_ = servers;
  tl::expected<void, std::string> surveyed;
  if (link.connected()) {
    // A round trip: the NATS server has our subscriptions before we ask.
    (void)natsConnection_FlushTimeout(nc, 1000);
    surveyed = survey(nc);
  }
  {
    std::lock_guard lock(replies_mutex_);
    if (surveyed && !refusal_.empty()) surveyed = tl::unexpected(refusal_);
    // Only a publisher that keeps its names answers as their holder: one that
    // gave way goes on answering as still surveying until it closes, or a
    // rival asking in between would give way to it too and both would refuse.
    if (surveyed) {
      surveying_ = false;
      rebuild_servers_reply();
    }
  }
  if (!surveyed) {
    close();
    return surveyed;
  }
  // The start-up avatars' `joined` go out here, before any frame (the ring
  // is for the bounded run-time changes); an edge that misses them while
  // NATS is down learns of the avatars from their frames.
  for (const Notice& n : pending_notices_)
    if (link.connected()) (void)natsConnection_Publish(nc, n.subject.c_str(), n.payload.data(), int(n.payload.size()));
  std::vector<Notice>().swap(pending_notices_);  // one per start-up avatar: not kept
  thread_ = std::thread([this] { run(); });
  return {};
}

void NatsPublisher::publish_avatar(AvatarSim& a) {
  const uint32_t generation = ++next_generation_;
  generations_[a.name()] = generation;
  const AvatarDescription d{.server = options_.server_name, .server_id = server_id_hex_, .generation = generation,
                            .avatar = a.name(), .hz = options_.hz, .kinds = options_.kinds, .skeleton = {}};
  auto description = encode_description(d, *a.skeleton_message());
  {
    std::lock_guard lock(replies_mutex_);
    descriptions_[a.name()] = std::move(description);
    // open() builds it once for all the start-up avatars (each rebuild lists every name).
    if (is_open()) rebuild_servers_reply();
  }
  for (const StreamKind k : options_.kinds) {
    PoseStream& stream = a.enable_stream(k);
    channels_.push_back({.avatar = &a, .kind = k, .subject = frame_subject(options_.scene, a.name(), k), .subscriber = StreamSubscriber(stream)});
  }
  queue_notice(a.name(), kJoinedToken, generation);
}

void NatsPublisher::queue_notice(const std::string& avatar, std::string_view notice, uint32_t generation) {
  // open() sends the start-up avatars' at once; run-time changes are bounded.
  if (is_open() && pending_notices_.size() >= kMaxPendingNotices) {
    pending_notices_.erase(pending_notices_.begin());
    stats_.nats_queue_full.fetch_add(1, std::memory_order_relaxed);
  }
  pending_notices_.push_back({notice_subject(options_.scene, avatar, notice),
                              encode_notice({.server = options_.server_name, .server_id = server_id_hex_, .generation = generation})});
}

std::optional<std::string> NatsPublisher::refuse_name(const std::string& name) const {
  if (!is_open() || is_subject_token(name)) return std::nullopt;
  return fmt::format("name \"{}\": this server publishes to NATS, where a name is 1..{} bytes of [A-Za-z0-9_-]", name,
                     kMaxSubjectToken);
}

void NatsPublisher::on_avatar_added(AvatarSim& a, const Glb&) {
  if (!is_open()) return;
  if (!is_subject_token(a.name())) {  // SceneEditor refuses such names while publishing
    log_event(LogLevel::kWarn, "nats_unpublishable_avatar", {{"avatar", a.name()}});
    return;
  }
  publish_avatar(a);
}

void NatsPublisher::on_avatar_removed(const AvatarSim& a) {
  if (!is_open()) return;
  const auto it = generations_.find(a.name());
  if (it == generations_.end()) return;
  std::erase_if(channels_, [&](const Channel& c) { return c.avatar == &a; });
  const uint32_t generation = it->second;
  generations_.erase(it);
  {
    std::lock_guard lock(replies_mutex_);
    descriptions_.erase(a.name());
    rebuild_servers_reply();
  }
  queue_notice(a.name(), kLeftToken, generation);
}

void NatsPublisher::on_avatar_replaced(const AvatarSim& old, AvatarSim& replacement, const Glb&) {
  if (!is_open() || !generations_.contains(old.name())) return;
  std::erase_if(channels_, [&](const Channel& c) { return c.avatar == &old; });
  publish_avatar(replacement);
}

void NatsPublisher::on_request(natsConnection* nc, natsSubscription*, natsMsg* msg, void* closure) {
  auto& self = *static_cast<NatsPublisher*>(closure);
  const char* reply = natsMsg_GetReply(msg);
  const std::string_view subject = natsMsg_GetSubject(msg);
  if (reply && *reply) {
    std::string servers;
    std::vector<std::byte> description;
    if (subject.ends_with(".servers")) {
      const auto rival = parse_rival({natsMsg_GetData(msg), std::size_t(natsMsg_GetDataLength(msg))});
      std::lock_guard lock(self.replies_mutex_);
      // Decided and answered under one lock with open()'s end of the survey,
      // so the rival reads the state this decision was made in.
      if (rival && self.surveying_ && self.refusal_.empty()) self.refusal_ = self.contest(*rival);
      servers = self.servers_reply_;
    } else {
      // posecast.SCENE.AVATAR.describe: the third token names the avatar.
      // Not while surveying: a publisher that then gives way would have an
      // edge asking in between take its description for the holder's. The
      // edges ask again (kRelayDescribeRetry, and on `joined`).
      std::string_view rest = subject.substr(kSubjectRoot.size() + 1 + self.options_.scene.size() + 1);
      rest.remove_suffix(std::string_view(".describe").size());
      std::lock_guard lock(self.replies_mutex_);
      if (const auto it = self.descriptions_.find(std::string(rest)); it != self.descriptions_.end() && !self.surveying_)
        description = it->second;
    }
    if (!servers.empty()) natsConnection_Publish(nc, reply, servers.data(), int(servers.size()));
    if (!description.empty()) natsConnection_Publish(nc, reply, description.data(), int(description.size()));
  }
  natsMsg_Destroy(msg);
}

bool NatsPublisher::push(std::string_view subject, const std::byte* bytes, std::size_t size) {
  const uint64_t tail = tail_.load(std::memory_order_relaxed);
  if (tail - head_.load(std::memory_order_acquire) == ring_.size() || subject.size() >= kMaxSubjectBytes) return false;
  // Free: the publisher's thread is done with it (head_ passed it).
  Slot& slot = ring_[tail % ring_.size()];
  // Only after an avatar with larger frames than any before joined, once per slot.
  if (size > slot.capacity) slot.bytes = std::make_unique<std::byte[]>(slot.capacity = size);
  std::memcpy(slot.subject.data(), subject.data(), subject.size());
  slot.subject[subject.size()] = '\0';
  std::memcpy(slot.bytes.get(), bytes, size);
  slot.size = uint32_t(size);
  tail_.store(tail + 1, std::memory_order_release);
  return true;
}

void NatsPublisher::on_fanout() {
  if (!is_open()) return;
  bool pushed = false;
  // Notices first: a `joined` precedes the avatar's first frame, a `left` follows its last.
  std::size_t sent = 0;
  for (; sent < pending_notices_.size(); ++sent) {
    const Notice& n = pending_notices_[sent];
    if (!push(n.subject, reinterpret_cast<const std::byte*>(n.payload.data()), n.payload.size())) break;
  }
  if (sent > 0) {
    pending_notices_.erase(pending_notices_.begin(), pending_notices_.begin() + std::ptrdiff_t(sent));
    pushed = true;
  }
  for (const Channel& c : channels_) {
    const SharedFrame* frame = c.avatar->io_latest()[std::size_t(c.kind)];
    // An edge's clients interpolate for themselves: fill frames are local (§6).
    if (frame == nullptr || frame->interpolated()) continue;
    if (!push(c.subject, frame->bytes().data(), frame->bytes().size())) {
      stats_.nats_queue_full.fetch_add(1, std::memory_order_relaxed);
      continue;
    }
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
      if (natsConnection_Publish(link_->connection(), slot.subject.data(), slot.bytes.get(), int(slot.size)) != NATS_OK) {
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
  channels_.clear();  // their subscribers end: the tick stops encoding for NATS
  close_subscription(requests_);
  close_subscription(servers_);
  if (!thread_.joinable()) return;
  stopping_.store(true, std::memory_order_release);
  wake_.fetch_add(1, std::memory_order_release);
  wake_.notify_one();
  thread_.join();
}

}  // namespace posecast::server
