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
#include "server/udp_channel.h"

namespace posecast::server {

namespace {

int64_t steady_ns() {
  return std::chrono::duration_cast<std::chrono::nanoseconds>(std::chrono::steady_clock::now().time_since_epoch()).count();
}

// POSE offset of avatar_id: after the framing header (PROTOCOL.md §6).
constexpr std::size_t kAvatarIdOffset = proto::kHeaderBytes;

nlohmann::json avatar_event(std::string_view event, const AvatarSim& a) {
  return {{"type", "event"}, {"event", event}, {"avatar", a.id()}, {"name", a.name()}};
}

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
  forget_after_ = o.forget_after;
  entries_.resize(kMaxRelayedAvatars);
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
  // seq_cst with the I/O thread's store of a new Entry::sim and its load of
  // this counter (retire()): either it sees us inside, or we see its store.
  self.frame_passes_.fetch_add(1);
  self.take_frame(natsMsg_GetSubject(msg), {reinterpret_cast<const std::byte*>(natsMsg_GetData(msg)),
                                            std::size_t(natsMsg_GetDataLength(msg))});
  self.frame_passes_.fetch_add(1);
  natsMsg_Destroy(msg);
}

NatsRelay::Entry* NatsRelay::entry_for(std::string_view name, uint32_t& index) {
  auto it = by_name_.find(name);
  if (it == by_name_.end()) {
    // A new avatar: the only allocation on this path, once per name.
    index = entry_count_.load(std::memory_order_relaxed);
    if (index >= kMaxRelayedAvatars) return nullptr;
    entries_[index] = std::make_unique<Entry>();
    entries_[index]->name = std::string(name);
    entry_count_.store(index + 1, std::memory_order_release);
    it = by_name_.emplace(entries_[index]->name, index).first;
  }
  index = it->second;
  return entries_[index].get();
}

void NatsRelay::take_frame(std::string_view subject, std::span<const std::byte> bytes) {
  const auto parts = split_frame_subject(subject);
  if (!parts) return;
  const int64_t now = steady_ns();
  const auto kind = parse_subject_token(parts->encoding);
  const bool joined = parts->encoding == kJoinedToken, left = parts->encoding == kLeftToken;
  if (!kind && !joined && !left) return;  // `describe` requests of other edges, or an encoding this server does not know
  uint32_t index = 0;
  Entry* entry = entry_for(parts->avatar, index);
  if (entry == nullptr) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  Entry& e = *entry;
  if (joined) {
    // A new instance may follow (a restart, a reload): no frame of it until described.
    e.held.store(true, std::memory_order_relaxed);
    e.has_sequence = false;
    return describe(index, now);
  }
  if (left) {
    if (bytes.size() > kMaxNoticeBytes) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
    // Rare: the copy and the post are the I/O thread's business from here.
    auto notice = std::make_shared<std::vector<std::byte>>(bytes.begin(), bytes.end());
    boost::asio::post(io_, [this, index, notice] { on_left(index, *notice); });
    return;
  }
  AvatarSim* a = e.sim.load();  // seq_cst: see on_frame
  if (a == nullptr || e.held.load(std::memory_order_relaxed)) {
    if (now - e.describe_sent_ns > std::chrono::nanoseconds(kRelayDescribeRetry).count()) describe(index, now);
    return;
  }
  if (!a->carries(*kind)) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  PoseStream& stream = a->stream(*kind);
  const auto split = proto::split_message(bytes);
  std::optional<proto::PoseHeader> h;
  if (split && split->header.type == proto::MessageType::kPose && split->total == bytes.size() &&
      bytes.size() <= stream.back_buffer().size())
    if (const auto r = proto::decode_pose(a->layout(), split->body, {scratch_locals_, scratch_matrices_});
        r && r->encoding == encoding_of(*kind) && r->space == space_of(*kind))
      h = *r;
  if (!h) {
    stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed);
    // Garbage, or frames of a skeleton we do not have (a publisher restarted
    // with another one while its `joined` was lost): ask which, now and then.
    if (now - e.describe_sent_ns > std::chrono::nanoseconds(kRelayDescribeRetry).count()) describe(index, now);
    return;
  }
  if (e.has_sequence && proto::sequence_newer(e.last_sequence, h->sequence)) {
    // A step back: its publisher started again. Held until described, so
    // its subscribers hear of the new instance before its frames.
    e.held.store(true, std::memory_order_relaxed);
    e.has_sequence = false;
    return describe(index, now);
  }
  e.last_sequence = h->sequence;
  e.has_sequence = true;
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
  if (!is_open()) return;  // closing
  Entry& e = *entries_[index];
  auto d = decode_description(reply);
  if (!d || d->avatar != e.name || d->kinds.empty()) {
    stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed);
    log_event(LogLevel::kWarn, "relay_bad_describe", {{"avatar", e.name}, {"error", d ? std::string("another avatar's description") : d.error()}});
    return;  // a held avatar stays held: its next frames ask again
  }
  AvatarSim* current = e.sim.load();
  const bool same_instance = current != nullptr && d->server_id == e.server_id && d->generation == e.generation;
  if (same_instance) return e.held.store(false, std::memory_order_relaxed);  // a second reply, or a false alarm
  if (current == nullptr && avatars_.size() >= kMaxRelayedAvatars) return;
  const uint32_t id = current ? current->id() : uint32_t(avatars_.size());
  auto sim = std::make_unique<AvatarSim>(id, std::move(d->skeleton), d->kinds, d->server);
  AvatarSim* a = sim.get();
  e.server_id = d->server_id;
  e.generation = d->generation;
  // Its first frame came before the description: fresh from now on.
  e.last_frame_ns.store(steady_ns(), std::memory_order_relaxed);
  if (current == nullptr) {
    avatars_.push_back(std::move(sim));
    ++live_;
    stats_.nats_relayed_avatars.store(live_, std::memory_order_relaxed);
    log_event(LogLevel::kInfo, "relay_avatar", {{"avatar", e.name}, {"id", id}, {"server", d->server}});
    e.sim.store(a);
    e.held.store(false, std::memory_order_relaxed);
    // A client that subscribed before the avatar came learns of it here.
    registry_.send_to_all(avatar_event("avatar_added", *a));
    return;
  }
  // Another instance under this name: its subscribers move to it as on a
  // reload (same id): the event, its SKELETON, then its frames.
  log_event(LogLevel::kInfo, "relay_avatar_replaced", {{"avatar", e.name}, {"id", id}, {"server", d->server}, {"generation", d->generation}});
  if (udp_) udp_->forget(id);  // its datagram encoder was sized for the old layout
  registry_.rebind(*current, *a, avatar_event("avatar_reloaded", *a), udp_);
  std::unique_ptr<AvatarSim> old = std::exchange(avatars_[id], std::move(sim));
  e.sim.store(a);
  e.held.store(false, std::memory_order_relaxed);
  retire(std::move(old));
}

void NatsRelay::on_left(uint32_t index, const std::vector<std::byte>& notice) {
  Entry& e = *entries_[index];
  const auto n = decode_notice(notice);
  if (!n) return void(stats_.nats_relay_rejected.fetch_add(1, std::memory_order_relaxed));
  // Only the instance described leaves: a late notice of an older one changes nothing.
  if (e.sim.load() == nullptr || n->server_id != e.server_id || n->generation != e.generation) return;
  forget(index, "left");
}

void NatsRelay::forget(uint32_t index, std::string_view why) {
  Entry& e = *entries_[index];
  AvatarSim* a = e.sim.load();
  if (a == nullptr) return;
  const uint32_t id = a->id();
  log_event(LogLevel::kInfo, "relay_avatar_removed", {{"avatar", e.name}, {"id", id}, {"reason", std::string(why)}});
  // Unsubscribed before the event is queued, so no frame of it can follow the event.
  registry_.drop_avatar(id, avatar_event("avatar_removed", *a));
  if (udp_) udp_->forget(id);
  e.sim.store(nullptr);
  e.held.store(false, std::memory_order_relaxed);
  e.server_id.clear();
  e.reported_stale = false;
  --live_;
  stats_.nats_relayed_avatars.store(live_, std::memory_order_relaxed);
  retire(std::move(avatars_[id]));  // leaves nullptr: ids are never reused
}

void NatsRelay::retire(std::unique_ptr<AvatarSim> sim) {
  const uint64_t pass = frame_passes_.load();  // seq_cst, after the store of the new Entry::sim
  if (pass % 2 == 1) retired_.push_back({std::move(sim), pass});
}

void NatsRelay::collect() {
  if (retired_.empty()) return;
  const uint64_t pass = frame_passes_.load();
  // A callback that was inside has left: any later one loads the new pointer.
  std::erase_if(retired_, [pass](const RetiredSim& r) { return r.pass != pass; });
}

void NatsRelay::check_stale() {
  const int64_t now = steady_ns();
  const uint32_t count = entry_count_.load(std::memory_order_acquire);
  collect();
  for (uint32_t i = 0; i < count; ++i) {
    Entry& e = *entries_[i];
    AvatarSim* a = e.sim.load(std::memory_order_acquire);
    if (a == nullptr) continue;
    const int64_t silent = now - e.last_frame_ns.load(std::memory_order_relaxed);
    if (silent > std::chrono::nanoseconds(forget_after_).count()) {
      forget(i, "stale");
      continue;
    }
    const bool stale = silent > std::chrono::nanoseconds(kRelayStale).count();
    if (stale == e.reported_stale) continue;
    e.reported_stale = stale;
    a->relay_stale().store(stale, std::memory_order_relaxed);
    log_event(LogLevel::kInfo, stale ? "relay_stale" : "relay_fresh", {{"avatar", a->name()}, {"id", a->id()}});
    registry_.send_to_subscribers(a->id(), avatar_event(stale ? "avatar_stale" : "avatar_fresh", *a));
  }
  stale_timer_.expires_after(kRelayStaleCheck);
  stale_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec && is_open()) check_stale();
  });
}

}  // namespace posecast::server
