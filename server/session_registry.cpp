#include "server/session_registry.h"

#include <algorithm>
#include <bit>
#include <chrono>
#include <utility>

#include <boost/asio/post.hpp>
#include <fmt/format.h>

#include "server/log.h"
#include "server/session.h"
#include "server/thread_names.h"
#include "server/udp_channel.h"

namespace posecast::server {

namespace {

// The fan-out's loops over the sessions prefetch what the next ones will
// read: a session is a pointer away, in memory no stride predicts, and the
// kernel's sends of a round evict all of it before the next (BENCHMARKS.md,
// "The next sessions prefetched"). A session's line with its subscription
// arrays' pointers this many sessions ahead; then, once that line is in,
// the array the step reads this many. Each step (~0.3 us to prepare, a
// system call to write or finish) outlasts a memory latency, so one ahead
// would cover a line; the array's prefetch reads the session's line, so it
// comes after that line's, and the distances leave room for the kernel's
// work between steps to delay either. Chosen, not tuned.
constexpr std::size_t kPrefetchSessionAhead = 8;
constexpr std::size_t kPrefetchArraysAhead = 4;

}  // namespace

tl::expected<int, std::string> check_io_threads(int threads) {
  if (threads < 1 || threads > kMaxIoThreads)
    return tl::unexpected(fmt::format("{} is out of 1..{} (the I/O thread plus its writers)", threads, kMaxIoThreads));
  return threads;
}

// Out of range only through an embedding's ServerOptions, which
// ServerApp::listen() refuses before any fan-out runs.
SessionRegistry::SessionRegistry(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars,
                                 ServerStats& stats, std::size_t memory_budget_bytes, AdmissionLimits limits,
                                 bool log_connections, int io_threads)
    : io_(io),
      avatars_(avatars),
      stats_(stats),
      limits_(limits),
      log_(log_connections),
      writers_(std::clamp(io_threads, 1, kMaxIoThreads), kIoThreadName) {
  budget_.limit = memory_budget_bytes;
}

void SessionRegistry::admit(const std::shared_ptr<Session>& s) {
  // A WebSocket whose handshake ends after a stop began.
  if (stopping_) return s->close("server stopping");
  if (sessions_.size() >= limits_.max_clients)
    return s->reject("server_full", fmt::format("server full ({} clients)", limits_.max_clients));
  if (const auto it = per_address_.find(s->address());
      limits_.max_per_address > 0 && it != per_address_.end() && it->second >= limits_.max_per_address)
    return s->reject("address_limit", fmt::format("too many connections from {} (limit {})", s->address().to_string(),
                                                  limits_.max_per_address));
  ++per_address_[s->address()];
  ++per_transport_[std::size_t(s->transport())];
  sessions_.push_back(s);
  stats_.clients.store(uint32_t(sessions_.size()), std::memory_order_relaxed);
  s->start();
}

void SessionRegistry::fan_out() {
  const auto now = Session::Clock::now();
  for (auto& a : avatars_) {
    if (!a) continue;  // removed
    std::array<const SharedFrame*, kStreamKinds>& latest = a->io_latest();
    // A stream never enabled has no frames: its io_latest stays nullptr.
    for (unsigned enabled = a->io_enabled_kinds(); enabled != 0; enabled &= enabled - 1) {
      const auto k = std::size_t(std::countr_zero(enabled));
      PoseStream& s = a->stream(StreamKind(k));
      const PoseStream::Slot* slot = s.subscribers.load(std::memory_order_relaxed) > 0 ? s.take_latest() : nullptr;
      // Copied once here; every subscriber of the stream shares the copy.
      latest[k] = slot ? &a->io_frames(StreamKind(k))->take(*slot) : nullptr;
    }
  }
  for (std::size_t i = 0; i < sessions_.size(); ++i) {
    if (i + kPrefetchSessionAhead < sessions_.size())
      sessions_[i + kPrefetchSessionAhead]->subscriptions().prefetch_array_pointers();
    if (i + kPrefetchArraysAhead < sessions_.size())
      sessions_[i + kPrefetchArraysAhead]->subscriptions().prefetch_fanout_states();
    if (Session& s = *sessions_[i]; s.prepare_fanout(now)) ready_.push_back(&s);
  }
  // Writer w takes the w-th of n contiguous, equal shares: balanced every
  // round whatever the transports and the churn, and in steady state (the
  // same sessions ready, in registry order) each session stays on one
  // writer's core from round to round.
  const std::size_t n = std::size_t(writers_.size());
  auto write = [this, n](std::size_t w) {
    const std::size_t end = ready_.size() * (w + 1) / n;
    for (std::size_t i = ready_.size() * w / n; i < end; ++i) {
      if (i + kPrefetchSessionAhead < end) ready_[i + kPrefetchSessionAhead]->prefetch_vtable_pointer();
      ready_[i]->write_fanout_batch();
    }
  };
  writers_.run(write);
  for (std::size_t i = 0; i < ready_.size(); ++i) {
    if (i + kPrefetchSessionAhead < ready_.size()) {
      ready_[i + kPrefetchSessionAhead]->prefetch_vtable_pointer();
      ready_[i + kPrefetchSessionAhead]->subscriptions().prefetch_array_pointers();
    }
    if (i + kPrefetchArraysAhead < ready_.size()) ready_[i + kPrefetchArraysAhead]->subscriptions().prefetch_inflight();
    ready_[i]->finish_fanout_write();
  }
  ready_.clear();  // empty between rounds: purge may free them
  purge();
  record_round(now);
}

void SessionRegistry::record_round(Session::Clock::time_point start) {
  if (stats_.fanout_reset_requested.exchange(false, std::memory_order_relaxed)) fanout_us_.clear();
  fanout_us_.add(uint64_t(std::chrono::duration_cast<std::chrono::microseconds>(Session::Clock::now() - start).count()));
  stats_.sr_fanout_us_p50.store(double(fanout_us_.percentile(0.5)), std::memory_order_relaxed);
  stats_.sr_fanout_us_p99.store(double(fanout_us_.percentile(0.99)), std::memory_order_relaxed);
  stats_.sr_fanout_us_max.store(double(fanout_us_.max()), std::memory_order_relaxed);
}

void SessionRegistry::send_to_subscribers(uint32_t avatar_id, const nlohmann::json& event) {
  for (std::size_t i = 0; i < sessions_.size(); ++i)
    if (!sessions_[i]->closed() && sessions_[i]->subscriptions().subscribed(avatar_id)) sessions_[i]->send_json(event);
}

void SessionRegistry::send_to_all(const nlohmann::json& event) {
  // Not before WELCOME: a client in its handshake expects WELCOME first, and
  // learns of every avatar there is from `list` after it.
  for (std::size_t i = 0; i < sessions_.size(); ++i)
    if (!sessions_[i]->closed() && sessions_[i]->welcomed()) sessions_[i]->send_json(event);
}

void SessionRegistry::drop_avatar(uint32_t avatar_id, const nlohmann::json& event) {
  for (std::size_t i = 0; i < sessions_.size(); ++i) {
    sessions_[i]->subscriptions().unsubscribe(avatar_id);  // closed ones too: nothing may point at the avatar
    if (!sessions_[i]->closed() && sessions_[i]->welcomed()) sessions_[i]->send_json(event);  // as send_to_all
  }
}

void SessionRegistry::rebind(const AvatarSim& old, AvatarSim& replacement, const nlohmann::json& event, UdpChannel* udp) {
  for (std::size_t i = 0; i < sessions_.size(); ++i) {
    Session& s = *sessions_[i];
    if (s.closed()) continue;
    const auto params = s.subscriptions().params(old.id());
    if (!params) continue;
    s.subscriptions().unsubscribe(old.id());
    s.send_json(event);
    if (s.closed()) continue;
    // The new slots may be larger: charged like a subscribe, the budget checked on the next one.
    const auto added = s.subscriptions().subscribe(replacement, params->kind, params->divisor, params->udp, params->fill);
    if (added == SubscriptionSet::Subscribed::kClosed) continue;
    if (params->udp && udp) udp->track(udp->token_for(s), replacement);
    s.send_bytes(replacement.skeleton_message());
  }
}

void SessionRegistry::remove_later() {
  if (dirty_) return;  // a purge is already on its way
  dirty_ = true;
  boost::asio::post(io_, [this] { purge(); });
}

void SessionRegistry::purge() {
  if (!dirty_) return;
  dirty_ = false;
  std::erase_if(sessions_, [this](const std::shared_ptr<Session>& s) {
    if (!s->closed()) return false;
    if (auto it = per_address_.find(s->address()); it != per_address_.end() && --it->second == 0) per_address_.erase(it);
    --per_transport_[std::size_t(s->transport())];
    return true;
  });
  stats_.clients.store(uint32_t(sessions_.size()), std::memory_order_relaxed);
  if (on_all_closed_ && sessions_.empty()) std::exchange(on_all_closed_, nullptr)();
}

void SessionRegistry::close_all(std::function<void()> on_all_closed) {
  stopping_ = true;
  on_all_closed_ = std::move(on_all_closed);
  const auto sessions = sessions_;  // closing may mark the registry dirty
  for (const auto& s : sessions) s->close_after_flush("server stopping");
  remove_later();  // a purge even when none is left to close
}

namespace {

// Before its HELLO a client has no name: null, not "".
nlohmann::json client_field(const Session& s) {
  return s.client_name().empty() ? nlohmann::json(nullptr) : nlohmann::json(s.client_name());
}

}  // namespace

void SessionRegistry::log_connect(const Session& s) const {
  if (log_)
    log_event(LogLevel::kInfo, "connect",
              {{"peer", s.name()}, {"client", client_field(s)}, {"transport", to_string(s.transport())}, {"clients", sessions_.size()}});
}

void SessionRegistry::log_disconnect(const Session& s, std::string_view reason) const {
  if (log_)
    log_event(LogLevel::kInfo, "disconnect",
              {{"peer", s.name()}, {"client", client_field(s)}, {"transport", to_string(s.transport())}, {"reason", reason}});
}

}  // namespace posecast::server
