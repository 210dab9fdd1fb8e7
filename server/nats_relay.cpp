#include "server/nats_relay.h"

#include <nats/nats.h>

#include <charconv>
#include <cstring>

#include <boost/asio/post.hpp>
#include <fmt/format.h>

#include "proto/framing.h"
#include "proto/pose_frame.h"
#include "server/log.h"
#include "server/nats_subjects.h"
#include "server/session_registry.h"

namespace posecast::server {

namespace {

int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// POSE offset of avatar_id: after the framing header (PROTOCOL.md §6).
constexpr std::size_t kAvatarIdOffset = proto::kHeaderBytes;

}  // namespace

NatsRelay::NatsRelay(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars,
                     SessionRegistry& registry, TickNotifier& notifier, ServerStats& stats)
    : io_(io), avatars_(avatars), registry_(registry), notifier_(notifier), stats_(stats), stale_timer_(io) {}

tl::expected<void, std::string> NatsRelay::open(NatsLink& link, const NatsRelayOptions& o) {
  if (!is_subject_token(o.scene)) return tl::unexpected(fmt::format("relay scene \"{}\": not a NATS subject token", o.scene));
  if (o.avatars != "*" && !is_subject_token(o.avatars))
    return tl::unexpected(fmt::format("relay avatars \"{}\": a name or *", o.avatars));
  link_ = &link;
  scene_ = o.scene;
  entries_.resize(kMaxRelayedAvatars);
  reported_stale_.assign(kMaxRelayedAvatars, false);
  scratch_locals_.resize(proto::kMaxWireNodes);
  scratch_matrices_.resize(proto::kMaxWireNodes);
  natsInbox* inbox = nullptr;
  natsStatus s = natsInbox_Create(&inbox);
  if (s == NATS_OK) inbox_ = inbox;
  natsInbox_Destroy(inbox);
  natsConnection* nc = link.connection();
  if (s == NATS_OK) s = natsConnection_Subscribe(&replies_, nc, (inbox_ + ".*").c_str(), on_described, this);
  if (s == NATS_OK)
    s = natsConnection_Subscribe(&frames_, nc, fmt::format("{}.{}.{}.*", kSubjectRoot, o.scene, o.avatars).c_str(), on_frame, this);
  if (s == NATS_OK) s = natsSubscription_SetPendingLimits(frames_, kRelayPendingMessages, kRelayPendingBytes);
  if (s == NATS_OK && link.connected()) (void)natsConnection_FlushTimeout(nc, 1000);  // subscribed at the NATS server on return
  if (s != NATS_OK) {
    close();
    return tl::unexpected(fmt::format("NATS subscribe: {}", natsStatus_GetText(s)));
  }
  check_stale();
  return {};
}

void NatsRelay::close() {
  close_subscription(frames_);
  close_subscription(replies_);
  stale_timer_.cancel();
}

void NatsRelay::on_frame(natsConnection*, natsSubscription*, natsMsg* msg, void* closure) {
  auto& self = *static_cast<NatsRelay*>(closure);
  self.take_frame(natsMsg_GetSubject(msg), {reinterpret_cast<const std::byte*>(natsMsg_GetData(msg)),
                                            std::size_t(natsMsg_GetDataLength(msg))});
  natsMsg_Destroy(msg);
}

void NatsRelay::take_frame(std::string_view subject, std::span<const std::byte> bytes) {
  const auto parts = split_frame_subject(subject);
  if (!parts) return;
  const auto kind = parse_subject_token(parts->encoding);
  if (!kind) return;  // `describe` requests of other edges, or an encoding this server does not know
  const int64_t now = steady_ns();
  auto it = by_name_.find(parts->avatar);
  if (it == by_name_.end()) {
    // A new avatar: the only allocation on this path, once per avatar.
    const uint32_t index = entry_count_.load(std::memory_order_relaxed);
    if (index >= kMaxRelayedAvatars) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
    entries_[index] = std::make_unique<Entry>();
    entries_[index]->name = std::string(parts->avatar);
    entry_count_.store(index + 1, std::memory_order_release);
    it = by_name_.emplace(entries_[index]->name, index).first;
  }
  Entry& e = *entries_[it->second];
  AvatarSim* a = e.sim.load(std::memory_order_acquire);
  if (a == nullptr) {
    if (now - e.describe_sent_ns > std::chrono::nanoseconds(kRelayDescribeRetry).count()) describe(it->second, now);
    return;
  }
  if (!a->carries(*kind)) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  PoseStream& stream = a->stream(*kind);
  const auto split = proto::split_message(bytes);
  if (!split || split->header.type != proto::MessageType::kPose || split->total != bytes.size() ||
      bytes.size() > stream.back_buffer().size())
    return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  const auto h = proto::decode_pose(a->layout(), split->body, {scratch_locals_, scratch_matrices_});
  if (!h || h->encoding != encoding_of(*kind) || h->space != space_of(*kind))
    return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  const std::span<std::byte> out = stream.back_buffer();
  std::memcpy(out.data(), bytes.data(), bytes.size());
  for (int i = 0; i < 4; ++i) out[kAvatarIdOffset + i] = std::byte(uint8_t(a->id() >> (8 * i)));
  stream.publish(bytes.size(), h->sequence);
  a->current_clip.store(h->clip, std::memory_order_relaxed);
  a->current_blended.store(h->flags & proto::kPoseFlagBlended, std::memory_order_relaxed);
  e.last_frame_ns.store(now, std::memory_order_relaxed);
  stats_.nats_relayed.fetch_add(1, std::memory_order_relaxed);
  // acq_rel: the frame's publish happens-before the I/O thread's on_wake() that reads this.
  if (!wake_pending_.exchange(true, std::memory_order_acq_rel)) notifier_.notify();
}

void NatsRelay::describe(uint32_t index, int64_t now_ns) {
  Entry& e = *entries_[index];
  e.describe_sent_ns = now_ns;
  const std::string reply = fmt::format("{}.{}", inbox_, index);
  natsConnection_PublishRequest(link_->connection(), describe_subject(scene_, e.name).c_str(), reply.c_str(), nullptr, 0);
}

void NatsRelay::on_described(natsConnection*, natsSubscription*, natsMsg* msg, void* closure) {
  auto& self = *static_cast<NatsRelay*>(closure);
  const std::string_view subject = natsMsg_GetSubject(msg);
  uint32_t index = 0;
  const std::string_view token = subject.substr(std::min(subject.size(), self.inbox_.size() + 1));
  const auto [end, ec] = std::from_chars(token.data(), token.data() + token.size(), index);
  if (ec == std::errc() && end == token.data() + token.size() && index < self.entry_count_.load(std::memory_order_acquire)) {
    const auto* data = reinterpret_cast<const std::byte*>(natsMsg_GetData(msg));
    auto reply = std::make_shared<std::vector<std::byte>>(data, data + natsMsg_GetDataLength(msg));
    boost::asio::post(self.io_, [&self, index, reply] { self.adopt(index, *reply); });
  }
  natsMsg_Destroy(msg);
}

void NatsRelay::adopt(uint32_t index, const std::vector<std::byte>& reply) {
  Entry& e = *entries_[index];
  if (e.sim.load(std::memory_order_relaxed) != nullptr || !is_open()) return;  // a second reply, or closing
  auto d = decode_description(reply);
  if (!d || d->avatar != e.name || d->kinds.empty()) {
    stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed);
    log_event(LogLevel::kWarn, "relay_bad_describe", {{"avatar", e.name}, {"error", d ? std::string("another avatar's description") : d.error()}});
    return;
  }
  if (avatars_.size() >= kMaxRelayedAvatars) return;
  auto sim = std::make_unique<AvatarSim>(uint32_t(avatars_.size()), std::move(d->skeleton), d->kinds, d->server);
  AvatarSim* a = sim.get();
  avatars_.push_back(std::move(sim));
  stats_.nats_relayed_avatars.store(avatars_.size(), std::memory_order_relaxed);
  log_event(LogLevel::kInfo, "relay_avatar", {{"avatar", e.name}, {"id", a->id()}, {"server", d->server}});
  // Its first frame came before the description: fresh from now on.
  e.last_frame_ns.store(steady_ns(), std::memory_order_relaxed);
  e.sim.store(a, std::memory_order_release);
  // A client that subscribed before the avatar came learns of it here.
  registry_.send_to_all({{"type", "event"}, {"event", "avatar_added"}, {"avatar", a->id()}, {"name", a->name()}});
}

void NatsRelay::check_stale() {
  const int64_t now = steady_ns();
  const uint32_t count = entry_count_.load(std::memory_order_acquire);
  for (uint32_t i = 0; i < count; ++i) {
    Entry& e = *entries_[i];
    AvatarSim* a = e.sim.load(std::memory_order_acquire);
    if (a == nullptr) continue;
    const bool stale = now - e.last_frame_ns.load(std::memory_order_relaxed) > std::chrono::nanoseconds(kRelayStale).count();
    if (stale == reported_stale_[i]) continue;
    reported_stale_[i] = stale;
    a->relay_stale.store(stale, std::memory_order_relaxed);
    log_event(LogLevel::kInfo, stale ? "relay_stale" : "relay_fresh", {{"avatar", a->name()}, {"id", a->id()}});
    registry_.send_to_subscribers(a->id(), {{"type", "event"}, {"event", stale ? "avatar_stale" : "avatar_fresh"},
                                            {"avatar", a->id()}, {"name", a->name()}});
  }
  stale_timer_.expires_after(kRelayStaleCheck);
  stale_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec && is_open()) check_stale();
  });
}

}  // namespace posecast::server
