#include "server/nats_link.h"

#include <nats/nats.h>

#include <algorithm>
#include <future>

#include <fmt/format.h>

#include "server/log.h"

namespace posecast::server {

namespace {

int64_t reconnect_delay(natsConnection*, int attempts, void*) {
  // attempts counts the rounds through the server list: 100, 200, 400, … ms, capped.
  const int64_t base = kNatsReconnectMin.count();
  return std::min<int64_t>(kNatsReconnectMax.count(), base << std::min(attempts, 10));
}

void on_error(natsConnection*, natsSubscription*, natsStatus err, void* closure) {
  auto& stats = static_cast<NatsLink*>(closure)->stats();
  if (err == NATS_SLOW_CONSUMER) stats.nats_slow_consumer.fetch_add(1, std::memory_order_relaxed);
  else stats.nats_errors.fetch_add(1, std::memory_order_relaxed);
}

void on_disconnected(natsConnection*, void* closure) {
  auto& link = *static_cast<NatsLink*>(closure);
  if (link.closing()) return;  // our own close
  auto& stats = link.stats();
  stats.nats_disconnects.fetch_add(1, std::memory_order_relaxed);
  stats.nats_connected.store(false, std::memory_order_relaxed);
  log_event(LogLevel::kWarn, "nats_disconnected", {});
}

void on_connected(natsConnection* nc, void* closure) {
  auto& stats = static_cast<NatsLink*>(closure)->stats();
  stats.nats_connected.store(true, std::memory_order_relaxed);
  char url[256] = "";
  natsConnection_GetConnectedUrl(nc, url, sizeof url);
  log_event(LogLevel::kInfo, "nats_connected", {{"url", std::string(url)}});
}

// libnats' last callback for a connection: after it, none runs with this closure.
void on_closed(natsConnection*, void* closure) { static_cast<NatsLink*>(closure)->note_closed(); }

void on_reconnected(natsConnection* nc, void* closure) {
  static_cast<NatsLink*>(closure)->stats().nats_reconnects.fetch_add(1, std::memory_order_relaxed);
  on_connected(nc, closure);
}

}  // namespace

tl::expected<void, std::string> NatsLink::connect(const std::string& url, const std::string& client_name, bool no_echo) {
  natsOptions* opts = nullptr;
  natsStatus s = natsOptions_Create(&opts);
  if (s == NATS_OK) s = natsOptions_SetServers(opts, nullptr, 0);
  if (s == NATS_OK) s = natsOptions_SetURL(opts, url.c_str());
  if (s == NATS_OK) s = natsOptions_SetName(opts, client_name.c_str());
  if (s == NATS_OK) s = natsOptions_SetNoEcho(opts, no_echo);
  if (s == NATS_OK) s = natsOptions_SetMaxReconnect(opts, -1);
  if (s == NATS_OK) s = natsOptions_SetReconnectWait(opts, kNatsReconnectMin.count());
  if (s == NATS_OK) s = natsOptions_SetCustomReconnectDelay(opts, reconnect_delay, nullptr);
  if (s == NATS_OK) s = natsOptions_SetTimeout(opts, 1000);
  // Frames published while disconnected are stale by the time it is back:
  // the publisher drops them itself; this only bounds what slips in between.
  if (s == NATS_OK) s = natsOptions_SetReconnectBufSize(opts, 1 << 20);
  if (s == NATS_OK) s = natsOptions_SetErrorHandler(opts, on_error, this);
  if (s == NATS_OK) s = natsOptions_SetDisconnectedCB(opts, on_disconnected, this);
  if (s == NATS_OK) s = natsOptions_SetReconnectedCB(opts, on_reconnected, this);
  if (s == NATS_OK) s = natsOptions_SetClosedCB(opts, on_closed, this);
  if (s == NATS_OK) s = natsOptions_SetRetryOnFailedConnect(opts, true, on_connected, this);
  if (s != NATS_OK) {
    natsOptions_Destroy(opts);
    return tl::unexpected(fmt::format("NATS options: {}", natsStatus_GetText(s)));
  }
  s = natsConnection_Connect(&nc_, opts);
  natsOptions_Destroy(opts);
  if (s == NATS_OK) {
    on_connected(nc_, this);
    return {};
  }
  if (s == NATS_NOT_YET_CONNECTED) {
    log_event(LogLevel::kWarn, "nats_not_yet_connected", {{"url", url}});
    return {};
  }
  nc_ = nullptr;
  return tl::unexpected(fmt::format("NATS {}: {}", url, natsStatus_GetText(s)));
}

void NatsLink::note_closed() {
  // Notified under the lock: close() may destroy the link as soon as it can
  // take the lock again, so this thread must be done with the condition first.
  std::lock_guard lock(closed_mutex_);
  closed_ = true;
  closed_cv_.notify_all();
}

bool NatsLink::connected() const { return nc_ && natsConnection_Status(nc_) == NATS_CONN_STATUS_CONNECTED; }

void close_subscription(natsSubscription*& sub) {
  if (!sub) return;
  std::promise<void> done;
  auto finished = done.get_future();
  const bool waits = natsSubscription_SetOnCompleteCB(
                         sub, [](void* p) { static_cast<std::promise<void>*>(p)->set_value(); }, &done) == NATS_OK &&
                     natsSubscription_Unsubscribe(sub) == NATS_OK;
  // A connection that is already closed completes nothing: then no callback is running either.
  if (waits) finished.wait_for(kNatsCloseWait);
  natsSubscription_Destroy(std::exchange(sub, nullptr));
}

void NatsLink::close() {
  if (!nc_) return;
  closing_.store(true, std::memory_order_relaxed);
  natsConnection_Close(nc_);
  // Callbacks run on libnats' own thread, after Close returns: wait for the
  // last one, so none runs on this link once it is gone.
  std::unique_lock lock(closed_mutex_);
  closed_cv_.wait_for(lock, kNatsCloseWait, [this] { return closed_; });
  lock.unlock();
  natsConnection_Destroy(std::exchange(nc_, nullptr));
}

}  // namespace posecast::server
