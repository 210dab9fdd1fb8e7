#include "server/metrics.h"

#include <fmt/format.h>

#include "posecast/version.h"

namespace posecast::server {

namespace {

class Exposition {
 public:
  // One metric family: its HELP and TYPE lines, then its samples.
  Exposition& family(std::string_view name, std::string_view type, std::string_view help) {
    name_ = name;
    fmt::format_to(std::back_inserter(out_), "# HELP {} {}\n# TYPE {} {}\n", name, help, name, type);
    return *this;
  }
  Exposition& sample(double value, std::string_view labels = {}, std::string_view suffix = {}) {
    fmt::format_to(std::back_inserter(out_), "{}{}{}{}{} {}\n", name_, suffix, labels.empty() ? "" : "{", labels,
                   labels.empty() ? "" : "}", value);
    return *this;
  }
  std::string take() { return std::move(out_); }

 private:
  std::string out_, name_;
};

double load(const std::atomic<uint64_t>& v) { return double(v.load(std::memory_order_relaxed)); }
double load(const std::atomic<double>& v) { return v.load(std::memory_order_relaxed); }

}  // namespace

std::string prometheus_text(const MetricsInputs& in) {
  const ServerStats& s = in.stats;
  Exposition e;
  // The info-metric idiom: the labels carry the build, the value is always 1.
  e.family("posecast_build_info", "gauge", "The server's version and the commit it was built from.")
      .sample(1, fmt::format("version=\"{}\",commit=\"{}\"", kVersion, kGitCommit));
  e.family("posecast_ticks_total", "counter", "Ticks run.").sample(load(s.ticks));
  e.family("posecast_late_ticks_total", "counter", "Ticks whose work ended after the next deadline.")
      .sample(load(s.late_ticks));
  e.family("posecast_skipped_ticks_total", "counter", "Tick deadlines skipped after a late tick.")
      .sample(load(s.skipped_ticks));
  e.family("posecast_tick_avatars_taken_over_total", "counter",
           "Avatars a tick thread ran from another's range, which had not reached them yet.")
      .sample(load(s.tick_avatars_taken_over));
  e.family("posecast_tick_seconds", "histogram", "Work time of each tick since the server started.");
  uint64_t cumulative = 0;
  for (std::size_t b = 0; b < s.tick_work.counts.size(); ++b) {
    cumulative += s.tick_work.counts[b].load(std::memory_order_relaxed);
    const std::string le = b < kTickBucketBoundsUs.size() ? fmt::format("{}", double(kTickBucketBoundsUs[b]) / 1e6)
                                                          : std::string("+Inf");
    e.sample(double(cumulative), fmt::format("le=\"{}\"", le), "_bucket");
  }
  e.sample(load(s.tick_work.sum_us) / 1e6, {}, "_sum").sample(double(cumulative), {}, "_count");
  e.family("posecast_tick_p99_seconds", "gauge", "99th percentile tick work time over the last stats window.")
      .sample(load(s.tick_us_p99) / 1e6);
  e.family("posecast_tick_rate_hertz", "gauge", "Configured tick rate.").sample(in.tick_hz);
  e.family("posecast_tick_threads", "gauge", "Threads the tick runs on (--tick-threads).").sample(in.tick_threads);
  e.family("posecast_io_threads", "gauge", "Threads the fan-out writes to sockets on (--io-threads).").sample(in.io_threads);
  e.family("posecast_tick_budget_seconds", "gauge", "The level-of-detail tick budget (0: off).").sample(load(s.lod_budget_us) / 1e6);
  e.family("posecast_tick_smoothed_seconds", "gauge", "Smoothed tick work time the budget is compared with.")
      .sample(load(s.lod_smoothed_tick_us) / 1e6);
  e.family("posecast_avatars_by_update_rate", "gauge", "Avatars by update rate (level of detail: updated every 1, 2 or 4 ticks).");
  for (std::size_t k = 0; k < s.lod_avatars_by_rate.size(); ++k)
    e.sample(load(s.lod_avatars_by_rate[k]), fmt::format("rate=\"{}\"", 1u << k));
  e.family("posecast_avatars", "gauge", "Avatars the server plays.").sample(double(in.avatars));
  e.family("posecast_clients", "gauge", "Connected clients by transport.");
  for (std::size_t t = 0; t < kTransports; ++t)
    e.sample(double(in.clients_by_transport[t]), fmt::format("transport=\"{}\"", to_string(Transport(t))));
  e.family("posecast_frames_sent_total", "counter", "POSE frames handed to clients' sockets.").sample(load(s.frames_sent));
  e.family("posecast_sent_bytes_total", "counter", "Bytes written to clients.").sample(load(s.bytes_sent));
  e.family("posecast_udp_frames_sent_total", "counter", "Pose frames sent as UDP datagrams.").sample(load(s.udp_frames_sent));
  e.family("posecast_udp_datagrams_sent_total", "counter", "UDP pose datagrams sent.").sample(load(s.udp_datagrams_sent));
  e.family("posecast_udp_sent_bytes_total", "counter", "Bytes sent in UDP datagrams.").sample(load(s.udp_bytes_sent));
  e.family("posecast_udp_datagrams_received_total", "counter", "UDP datagrams received.").sample(load(s.udp_datagrams_received));
  e.family("posecast_udp_datagrams_dropped_total", "counter", "UDP datagrams received and dropped (malformed, wrong token, replayed).")
      .sample(load(s.udp_malformed) + load(s.udp_wrong_token) + load(s.udp_replayed));
  e.family("posecast_nats_connected", "gauge", "1 while the NATS connection is up (PROTOCOL.md §13).")
      .sample(s.nats_connected.load(std::memory_order_relaxed) ? 1 : 0);
  e.family("posecast_nats_published_total", "counter", "Frames handed to NATS.").sample(load(s.nats_published));
  e.family("posecast_nats_published_bytes_total", "counter", "Bytes of the frames handed to NATS.").sample(load(s.nats_published_bytes));
  e.family("posecast_nats_dropped_total", "counter", "Frames not published: queue full, or the NATS connection down.");
  e.sample(load(s.nats_queue_full), "reason=\"queue_full\"").sample(load(s.nats_disconnected_drops), "reason=\"disconnected\"");
  e.family("posecast_nats_relayed_total", "counter", "Frames an edge took from NATS.").sample(load(s.nats_relayed));
  e.family("posecast_nats_relay_rejected_total", "counter", "Messages an edge dropped as malformed or unknown.")
      .sample(load(s.nats_relay_rejected));
  e.family("posecast_nats_slow_consumer_total", "counter", "libnats slow-consumer events (received messages dropped).")
      .sample(load(s.nats_slow_consumer));
  e.family("posecast_nats_reconnects_total", "counter", "NATS reconnections.").sample(load(s.nats_reconnects));
  e.family("posecast_dropped_frames_total", "counter", "Frames replaced by a newer one before a slow client took them.")
      .sample(load(s.dropped_frames));
  e.family("posecast_frames_per_second", "gauge", "Frames sent per second over the last stats window.")
      .sample(load(s.frames_per_s));
  e.family("posecast_sent_bytes_per_second", "gauge", "Bytes sent per second over the last stats window.")
      .sample(load(s.bytes_per_s));
  e.family("posecast_client_memory_bytes", "gauge", "Bytes clients make the server hold (queues, slots, buffers).")
      .sample(double(in.memory.used));
  e.family("posecast_memory_budget_bytes", "gauge", "Server-wide limit on client_memory_bytes.")
      .sample(double(in.memory.limit));
  e.family("process_resident_memory_bytes", "gauge", "Resident set size of the server process.")
      .sample(double(in.resident_bytes));
  return e.take();
}

}  // namespace posecast::server
