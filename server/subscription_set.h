#pragma once
// SubscriptionSet: what one peer (a client, whatever its transport) is sent,
// and the rules that keep a slow or hostile peer from costing the server or
// the other peers. No socket in it: a transport takes the next batch of
// buffers, writes them with one gathered write, and reports completion.
//  * An ordered queue of control replies and SKELETONs, never dropped:
//    bounded by kMaxQueuedReplies replies and by the peer's byte budget.
//  * Per subscription one latest-wins POSE slot: a newer frame replaces an
//    unsent one (counted as dropped). A slot references the stream's
//    SharedFrame, which every subscriber of the stream shares (the fan-out
//    copies each stream's frame once): a subscription copies no bytes, and
//    nothing is allocated in steady state.
//  * Every byte it holds is charged to the peer's ClientBytes account.
//  * Slow-peer verdicts: a write in flight for longer than write_timeout, or
//    more than half of the frames dropped over that window.
//  * A UDP subscription (PROTOCOL.md §12) is one like the others (one per
//    avatar, its budget, its stream kept encoding) whose frames leave through
//    the UdpChannel instead of this peer's transport: it has no frame slots
//    and is never in a batch.
// I/O thread only.
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <deque>
#include <memory>
#include <optional>
#include <span>
#include <string>
#include <unordered_map>
#include <vector>

#include "anim/prefetch.h"
#include "server/avatar_sim.h"
#include "server/memory_budget.h"
#include "server/server_stats.h"
#include "server/shared_frame.h"

namespace posecast::server {

inline constexpr std::size_t kMaxQueuedReplies = 64;
// A peer holds at most this many subscriptions (each costs its slots, so the
// byte budget usually binds first).
inline constexpr std::size_t kMaxSubscriptions = 65536;

struct PeerLimits {
  std::chrono::milliseconds write_timeout{5000};  // also the drop-ratio window
  std::size_t client_budget_bytes = kDefaultClientBudgetBytes;
};

class SubscriptionSet {
 public:
  using Clock = std::chrono::steady_clock;
  using Bytes = std::shared_ptr<const std::vector<std::byte>>;

  SubscriptionSet(MemoryBudget& server_budget, const PeerLimits& limits, ServerStats& stats);
  SubscriptionSet(const SubscriptionSet&) = delete;
  SubscriptionSet& operator=(const SubscriptionSet&) = delete;

  // Queues a message in order. Returns why the peer must be closed (reply
  // queue or byte budget exceeded), or nothing.
  std::optional<std::string> queue(Bytes message, bool is_reply);

  // What subscribing to these avatars in `kind` would newly cost: frame slots
  // of avatars not yet subscribed in that kind, and their SKELETONs.
  std::size_t subscribe_cost(std::span<AvatarSim* const> avatars, StreamKind kind, bool udp = false) const;
  enum class Subscribed { kAdded, kUpdated, kClosed };
  // Adds a subscription, or updates the peer's subscription to that avatar
  // (kind, divisor, fill). The caller queues the SKELETON for kAdded; the
  // caller checks the budgets first with subscribe_cost. With `fill` (PROTOCOL.md §4,
  // not for UDP) the subscription also takes the avatar's interpolated frames.
  Subscribed subscribe(AvatarSim& avatar, StreamKind kind, uint32_t divisor, bool udp = false, bool fill = false);
  bool unsubscribe(uint32_t avatar_id);
  // The live subscription to an avatar, as subscribe() was given it.
  struct Params {
    StreamKind kind;
    uint32_t divisor;
    bool udp;
    bool fill;
  };
  std::optional<Params> params(uint32_t avatar_id) const;
  std::vector<uint32_t> subscribed_ids() const;
  std::size_t subscription_count() const { return active_.size(); }
  bool subscribed(uint32_t avatar_id) const { return active_.contains(avatar_id); }

  // Fan-out: take each subscription's newest frame (AvatarSim::io_latest).
  void offer_frames();
  // The live UDP subscriptions: f(AvatarSim&, divisor).
  template <typename F>
  void for_each_udp(F&& f) const {
    for (std::size_t i = 0; i < fanout_.size(); ++i)
      if (fanout_[i].udp && fanout_[i].live()) f(*subs_[i].avatar, fanout_[i].divisor);
  }
  // Why the peer is too slow to keep, or nothing. Also rolls the drop window.
  std::optional<std::string> slow_verdict(Clock::time_point now);

  // Hints for the fan-out's loops over the sessions (SessionRegistry::
  // fan_out), with no effect on what they do: the lines of the arrays'
  // pointers; then, once those are in, the subscriptions' hot array, which
  // offer_frames reads, or the frames of the batch in flight, which
  // write_done lets go.
  void prefetch_array_pointers() const {
    anim::prefetch_lines(&fanout_, sizeof fanout_);
    anim::prefetch_lines(&inflight_, sizeof inflight_);
  }
  void prefetch_fanout_states() const { anim::prefetch_lines(fanout_.data(), fanout_.size() * sizeof(FanoutState)); }
  void prefetch_inflight() const { anim::prefetch_lines(inflight_.data(), inflight_.size() * sizeof(FrameRef)); }
  // Write side. take_batch hands every queued message and pending frame to
  // `push` (as spans that stay valid until write_done) and returns how many
  // buffers it gave; nothing while a batch is in flight. `started` is a time
  // no later than the write's start, which slow_verdict measures a stall
  // from: the fan-out passes its round's start, read once for all its
  // sessions (on some VMs a clock read is a tenth of the user-space cost of
  // a session's batch); without it, the clock is read when there is a batch.
  template <typename Push>
  std::size_t take_batch(Push&& push, std::optional<Clock::time_point> started = std::nullopt);
  bool writing() const { return writing_; }
  void write_done();

  // On close: every subscription stops at once (the tick stops encoding for
  // it); later subscribes are refused. Buffers are freed with the set.
  void release_all();

  ClientBytes& account() { return account_; }
  std::size_t queued_messages() const { return queue_.size(); }

 private:
  // What the fan-out reads and writes of a subscription. All of a set's are
  // in one array in subscribe order, two to a line, which offer_frames and
  // take_batch read front to back: a round's two passes touch half a line
  // per subscription, in sequence, instead of a line of a separate object
  // each (BENCHMARKS.md, "Subscriptions in one array").
  struct alignas(32) FanoutState {
    // The avatar's io_latest() of the subscription's kind, read without the
    // avatar's lines; nullptr once the subscription ended (unsubscribed or
    // closed): it is erased after the next write.
    const SharedFrame* const* latest = nullptr;
    FrameRef pending;  // the newest frame not yet in a batch
    uint32_t divisor = 1;
    uint32_t last_offered = 0;  // sequence of the last frame offered to it
    bool udp = false;
    bool fill = false;  // it takes interpolated frames (it holds a fill count: Subscription::fill_subscriber)
    bool has_offered = false;
    bool live() const { return latest != nullptr; }
  };
  static_assert(sizeof(FanoutState) == 32, "two to a cache line");
  // The rest of the subscription at the same index of subs_: what
  // subscribing, listing and erasing read.
  struct Subscription {
    AvatarSim* avatar = nullptr;  // only while live: a removed or reloaded avatar is freed after its subscriptions end
    StreamSubscriber subscriber;  // held while live
    StreamSubscriber fill_subscriber;  // held while FanoutState::fill
    StreamKind kind = StreamKind::kTrsQ;
    std::size_t charged = 0;  // slot bytes charged to the account, released when it is erased
    // Keeps the frames of pending and of the batch in flight valid after
    // the avatar is gone: fanout_ and inflight_, declared after subs_, let
    // their frames go first. A subscription in the batch in flight is not
    // erased before write_done, which lets its frame go.
    std::shared_ptr<SharedFrames> frames;
  };
  struct Queued {
    Bytes bytes;
    bool is_reply = false;
  };
  static std::size_t slot_bytes(const AvatarSim& avatar, StreamKind kind, bool udp);
  void set_fill(std::size_t i, bool fill);
  // Both counts released: after this nothing of subscription i points into
  // its avatar.
  void end_subscription(std::size_t i);
  // Frees subscriptions that ended and are in no batch; runs after each write.
  void erase_inactive();

  ClientBytes account_;
  const PeerLimits& limits_;
  ServerStats& stats_;
  std::deque<Queued> queue_;
  std::size_t queued_replies_ = 0;
  std::vector<Queued> batch_messages_;
  // Subscription i is subs_[i] and fanout_[i], in subscribe order; ended
  // ones until erased.
  std::vector<Subscription> subs_;
  std::vector<FanoutState> fanout_;
  std::unordered_map<uint32_t, std::size_t> active_;  // avatar id -> index of its one live subscription
  // The frames of the batch in flight, in one array rather than in their
  // subscriptions, so that write_done lets them go without visiting a
  // subscription (a fan-out round touches each subscription's line once per
  // pass: BENCHMARKS.md, "Two passes"). After subs_: destroyed before the
  // subscriptions' SharedFrames. Reserved at subscribe, so take_batch does
  // not allocate.
  std::vector<FrameRef> inflight_;
  // Subscriptions whose pending holds a frame: take_batch visits them only
  // when there are some, so a write's completion, which always tries the
  // next batch, usually visits none.
  std::size_t pending_frames_ = 0;
  bool writing_ = false, released_ = false;
  Clock::time_point write_started_{};
  Clock::time_point window_start_ = Clock::now();
  uint64_t window_produced_ = 0, window_dropped_ = 0;
};

template <typename Push>
std::size_t SubscriptionSet::take_batch(Push&& push, std::optional<Clock::time_point> started) {
  if (writing_) return 0;
  std::size_t buffers = 0;
  batch_messages_.clear();
  while (!queue_.empty()) {
    if (queue_.front().is_reply) --queued_replies_;
    batch_messages_.push_back(std::move(queue_.front()));
    queue_.pop_front();
    push(std::span<const std::byte>(*batch_messages_.back().bytes));
    ++buffers;
  }
  if (pending_frames_ > 0) {
    for (FanoutState& f : fanout_) {
      if (!f.pending) continue;
      if (!f.live()) {
        f.pending.reset();  // ended since it was offered
        continue;
      }
      push(f.pending->bytes());
      inflight_.push_back(std::move(f.pending));
    }
    pending_frames_ = 0;
  }
  const std::size_t frames = inflight_.size();
  buffers += frames;
  if (buffers == 0) return 0;
  writing_ = true;
  write_started_ = started ? *started : Clock::now();
  stats_.frames_sent.fetch_add(frames, std::memory_order_relaxed);
  return buffers;
}

}  // namespace posecast::server
