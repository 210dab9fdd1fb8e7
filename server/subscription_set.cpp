#include "server/subscription_set.h"

#include <algorithm>

#include <fmt/format.h>

namespace posecast::server {

SubscriptionSet::SubscriptionSet(MemoryBudget& server_budget, const PeerLimits& limits, ServerStats& stats)
    : account_(server_budget, limits.client_budget_bytes), limits_(limits), stats_(stats) {}

std::optional<std::string> SubscriptionSet::queue(Bytes message, bool is_reply) {
  const std::size_t size = message->size();
  queue_.push_back({std::move(message), is_reply});
  queued_replies_ += is_reply;
  const bool within_budget = account_.charge(size);
  if (queued_replies_ > kMaxQueuedReplies) return "too many requests: reply queue full";
  if (!within_budget)
    return fmt::format("over the client memory budget ({} bytes held, limit {})", account_.held(), account_.limit());
  return std::nullopt;
}

std::size_t SubscriptionSet::slot_bytes(const AvatarSim& avatar, StreamKind kind, bool udp) {
  // Its entry in active_ (a node and a bucket), roughly.
  constexpr std::size_t kIndexEntryBytes = 48;
  // Its records in subs_, fanout_ and inflight_, twice over with the
  // vectors' growth.
  constexpr std::size_t kRecordBytes = 2 * (sizeof(Subscription) + sizeof(FanoutState) + sizeof(FrameRef));
  // The two frames it may hold (pending, in flight): shared with the stream's
  // other subscribers, they usually cost far less, but a slow peer can hold
  // frames no one else does, and the budget is a bound.
  return kRecordBytes + kIndexEntryBytes + (udp ? 0 : 2 * avatar.max_frame_bytes(kind));
}

std::size_t SubscriptionSet::subscribe_cost(std::span<AvatarSim* const> avatars, StreamKind kind, bool udp) const {
  std::size_t cost = 0;
  for (const AvatarSim* a : avatars) {
    const auto it = active_.find(a->id());
    if (it == active_.end()) cost += a->skeleton_message()->size();
    if (it == active_.end() || subs_[it->second].kind != kind || fanout_[it->second].udp != udp)
      cost += slot_bytes(*a, kind, udp);
  }
  return cost;
}

SubscriptionSet::Subscribed SubscriptionSet::subscribe(AvatarSim& avatar, StreamKind kind, uint32_t divisor, bool udp,
                                                       bool fill) {
  if (released_) return Subscribed::kClosed;
  const auto it = active_.find(avatar.id());
  if (it != active_.end() && subs_[it->second].kind == kind && fanout_[it->second].udp == udp) {
    fanout_[it->second].divisor = divisor;  // same slots, same stream: nothing to allocate
    set_fill(it->second, fill);
    return Subscribed::kUpdated;
  }
  // Another kind for this avatar: the old subscription ends (its slots are
  // freed once no batch holds them) and a new one takes its place.
  const bool existed = unsubscribe(avatar.id());
  const std::size_t i = subs_.size();
  Subscription& s = subs_.emplace_back();
  FanoutState& f = fanout_.emplace_back();
  s.avatar = &avatar;
  s.kind = kind;
  f.latest = &avatar.io_latest()[std::size_t(kind)];
  f.divisor = divisor;
  f.udp = udp;
  if (!udp) s.frames = avatar.io_frames(kind);
  PoseStream& stream = avatar.enable_stream(kind);
  s.subscriber = StreamSubscriber(stream);
  set_fill(i, fill);
  // The caller checked the budgets with subscribe_cost; released in erase_inactive.
  s.charged = slot_bytes(avatar, kind, udp);
  account_.charge(s.charged);
  active_[avatar.id()] = i;
  // No allocation in take_batch. Grown by doubling, as push_back would: a
  // subscribe of K avatars reallocates (and moves a batch in flight's
  // references, not its frames) about log K times, not K.
  if (inflight_.capacity() < subs_.size()) inflight_.reserve(std::max(subs_.size(), 2 * inflight_.capacity()));
  return existed ? Subscribed::kUpdated : Subscribed::kAdded;
}

std::optional<SubscriptionSet::Params> SubscriptionSet::params(uint32_t avatar_id) const {
  const auto it = active_.find(avatar_id);
  if (it == active_.end()) return std::nullopt;
  const FanoutState& f = fanout_[it->second];
  return Params{subs_[it->second].kind, f.divisor, f.udp, f.fill};
}

void SubscriptionSet::set_fill(std::size_t i, bool fill) {
  if (fill == fanout_[i].fill) return;
  fanout_[i].fill = fill;
  Subscription& s = subs_[i];
  if (!fill) return s.fill_subscriber.reset();
  s.fill_subscriber = s.avatar->subscribe_fill(s.kind);
}

void SubscriptionSet::end_subscription(std::size_t i) {
  subs_[i].subscriber.reset();
  subs_[i].fill_subscriber.reset();
  fanout_[i].latest = nullptr;
  fanout_[i].fill = false;
}

bool SubscriptionSet::unsubscribe(uint32_t avatar_id) {
  const auto it = active_.find(avatar_id);
  if (it == active_.end()) return false;
  end_subscription(it->second);
  active_.erase(it);
  return true;
}

void SubscriptionSet::erase_inactive() {
  if (subs_.size() == active_.size()) return;
  // Both arrays closed up in step; the live ones that move get their new index.
  std::size_t kept = 0;
  for (std::size_t i = 0; i < subs_.size(); ++i) {
    if (!fanout_[i].live()) {
      pending_frames_ -= bool(fanout_[i].pending);
      fanout_[i].pending.reset();  // before its SharedFrames may go with subs_[i]
      account_.release(subs_[i].charged);  // not from the avatar: a removed avatar may be freed by now
      continue;
    }
    if (kept != i) {
      fanout_[kept] = std::move(fanout_[i]);
      subs_[kept] = std::move(subs_[i]);
      active_.find(subs_[kept].avatar->id())->second = kept;  // a live subscription is in active_, its avatar alive
    }
    ++kept;
  }
  fanout_.erase(fanout_.begin() + std::ptrdiff_t(kept), fanout_.end());
  subs_.erase(subs_.begin() + std::ptrdiff_t(kept), subs_.end());
}

std::vector<uint32_t> SubscriptionSet::subscribed_ids() const {
  std::vector<uint32_t> ids;
  ids.reserve(active_.size());
  for (std::size_t i = 0; i < subs_.size(); ++i)
    if (fanout_[i].live()) ids.push_back(subs_[i].avatar->id());  // in subscribe order
  return ids;
}

void SubscriptionSet::offer_frames() {
  for (FanoutState& s : fanout_) {
    if (!s.live() || s.udp) continue;
    const SharedFrame* frame = *s.latest;
    if (frame == nullptr || frame->sequence() % s.divisor != 0 || (frame->interpolated() && !s.fill)) continue;
    // Frames of this subscription that never reached it: the tick published
    // more than one between two fan-outs (after a late tick), so only the
    // newest was taken. Sequences are u32 and wrap.
    const bool had_pending = bool(s.pending);
    uint64_t dropped = s.has_offered ? (frame->sequence() - s.last_offered) / s.divisor : 1;
    dropped = dropped > 0 ? dropped - 1 : 0;
    dropped += had_pending;  // latest wins: the unsent older frame is dropped
    s.last_offered = frame->sequence();
    s.has_offered = true;
    if (dropped) {
      window_dropped_ += dropped;
      window_produced_ += dropped - had_pending;
      stats_.dropped_frames.fetch_add(dropped, std::memory_order_relaxed);
    }
    s.pending = FrameRef(*frame);
    pending_frames_ += !had_pending;
    ++window_produced_;
  }
}

std::optional<std::string> SubscriptionSet::slow_verdict(Clock::time_point now) {
  if (writing_ && now - write_started_ > limits_.write_timeout)
    return fmt::format("write stalled for more than {} ms", limits_.write_timeout.count());
  if (now - window_start_ >= limits_.write_timeout) {
    if (window_produced_ > 0 && window_dropped_ * 2 > window_produced_)
      return fmt::format("too slow: dropped {} of {} frames in {} ms", window_dropped_, window_produced_,
                         limits_.write_timeout.count());
    window_start_ = now;
    window_produced_ = window_dropped_ = 0;
  }
  return std::nullopt;
}

void SubscriptionSet::write_done() {
  writing_ = false;
  for (const Queued& m : batch_messages_) account_.release(m.bytes->size());
  batch_messages_.clear();
  inflight_.clear();  // back to their streams' spares for the next fan-out
  erase_inactive();
}

void SubscriptionSet::release_all() {
  released_ = true;
  for (const auto& [id, i] : active_) end_subscription(i);
  active_.clear();
}

}  // namespace posecast::server
