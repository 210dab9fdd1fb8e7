#include "server/control_handler.h"

#include <unistd.h>

#include <charconv>
#include <cstdio>

#include <fmt/format.h>

#include "anim/gltf_import.h"
#include "proto/control.h"
#include "proto/handshake.h"
#include "server/session.h"
#include "server/tick_loop.h"

namespace posecast::server {

using nlohmann::json;

uint64_t resident_bytes() {
  FILE* f = std::fopen("/proc/self/statm", "r");
  if (!f) return 0;
  unsigned long size = 0, resident = 0;
  const int n = std::fscanf(f, "%lu %lu", &size, &resident);
  std::fclose(f);
  return n == 2 ? uint64_t(resident) * uint64_t(::sysconf(_SC_PAGESIZE)) : 0;
}

ControlHandler::ControlHandler(std::vector<std::unique_ptr<AvatarSim>>& avatars, CommandQueue& commands,
                               ServerStats& stats, const TickLoop& tick, uint64_t server_id, double window_s)
    : avatars_(avatars), commands_(commands), stats_(stats), tick_(tick), server_id_(server_id), window_s_(window_s) {}

std::shared_ptr<const std::vector<std::byte>> ControlHandler::welcome_message() const {
  proto::Welcome w;
  w.tick_hz = uint16_t(tick_.hz());
  w.server_id = server_id_;
  w.server_time_us = uint64_t(
      std::chrono::duration_cast<std::chrono::microseconds>(TickLoop::Clock::now() - tick_.start_time()).count());
  w.tick = tick_.current_tick();
  w.server_name = "posecast-server";
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(w));
  (void)proto::encode(w, *bytes);
  return bytes;
}

AvatarSim* ControlHandler::find(const std::string& key) const {
  for (const auto& a : avatars_)
    if (a->name() == key) return a.get();
  uint32_t id = 0;
  const auto [p, ec] = std::from_chars(key.data(), key.data() + key.size(), id);
  if (ec == std::errc() && p == key.data() + key.size() && id < avatars_.size()) return avatars_[id].get();
  return nullptr;
}

json ControlHandler::stats_json() const {
  const double uptime = std::chrono::duration<double>(TickLoop::Clock::now() - tick_.start_time()).count();
  auto r = [](const std::atomic<double>& v) { return v.load(std::memory_order_relaxed); };
  auto u = [](const std::atomic<uint64_t>& v) { return v.load(std::memory_order_relaxed); };
  json j = proto::make_reply("stats", std::nullopt);
  j["uptime_s"] = uptime;
  j["tick_hz"] = tick_.hz();
  j["ticks"] = u(stats_.ticks);
  j["tick_us_p50"] = r(stats_.tick_us_p50);
  j["tick_us_p99"] = r(stats_.tick_us_p99);
  j["tick_us_max"] = r(stats_.tick_us_max);
  j["tick_jitter_us_p99"] = r(stats_.tick_jitter_us_p99);
  j["late_ticks"] = u(stats_.late_ticks);
  j["skipped_ticks"] = u(stats_.skipped_ticks);
  j["avatars"] = avatars_.size();
  j["clients"] = stats_.clients.load(std::memory_order_relaxed);
  j["frames_per_s"] = r(stats_.frames_per_s);
  j["bytes_per_s"] = r(stats_.bytes_per_s);
  j["dropped_frames"] = u(stats_.dropped_frames);
  j["cpu_us_per_tick"] = r(stats_.cpu_us_per_tick);
  j["rss_bytes"] = resident_bytes();
  j["window_s"] = window_s_;
  j["since_reset"] = {{"ticks", u(stats_.sr_ticks)},
                      {"tick_us_p50", r(stats_.sr_tick_us_p50)},
                      {"tick_us_p99", r(stats_.sr_tick_us_p99)},
                      {"tick_us_max", r(stats_.sr_tick_us_max)},
                      {"tick_jitter_us_p99", r(stats_.sr_jitter_us_p99)},
                      {"late_ticks", u(stats_.sr_late)},
                      {"skipped_ticks", u(stats_.sr_skipped)}};
  return j;
}

void ControlHandler::handle(Session& session, std::string_view text) {
  std::string why;
  auto req = proto::parse_request(text, &why);
  if (!req) {
    // A well-framed but wrong request gets an error; the connection stays.
    const auto code = req.error() == proto::ProtoError::kBadJson ? "bad_json" : "bad_field";
    return session.send_json(proto::make_error(std::nullopt, code, why));
  }
  const auto id = req->id;
  auto select = [&](const proto::AvatarSelector& sel, std::vector<AvatarSim*>& out) -> bool {
    if (sel.all)
      for (const auto& a : avatars_) out.push_back(a.get());
    for (const std::string& name : sel.names) {
      AvatarSim* a = find(name);
      if (!a) {
        session.send_json(proto::make_error(id, "unknown_avatar", fmt::format("no avatar \"{}\"", name)));
        return false;
      }
      out.push_back(a);
    }
    return true;
  };
  switch (req->type) {
    case proto::RequestType::kList: {
      json reply = proto::make_reply("avatars", id);
      reply["avatars"] = json::array();
      for (const auto& a : avatars_) {
        reply["avatars"].push_back({{"id", a->id()},
                                    {"name", a->name()},
                                    {"source", a->source()},
                                    {"clip", a->current_clip.load(std::memory_order_relaxed)},
                                    {"clips", a->clip_names()},
                                    {"rate", a->current_rate.load(std::memory_order_relaxed)},
                                    {"paused", a->current_paused.load(std::memory_order_relaxed)},
                                    {"joints", a->joint_count()}});
      }
      return session.send_json(reply);
    }
    case proto::RequestType::kSubscribe: {
      std::vector<AvatarSim*> targets;
      if (!select(req->avatars, targets)) return;
      if (session.subscribed_ids().size() + targets.size() > kMaxSubscriptions)
        return session.send_json(proto::make_error(id, "bad_field", "too many subscriptions"));
      json reply = proto::make_reply("subscribed", id);
      reply["avatars"] = json::array();
      for (AvatarSim* a : targets) reply["avatars"].push_back(a->id());
      // The reply goes first, then each SKELETON, then frames (ordered queue).
      session.send_json(reply);
      for (AvatarSim* a : targets) session.subscribe(*a, stream_kind(req->encoding, req->space), req->rate_divisor);
      return;
    }
    case proto::RequestType::kUnsubscribe: {
      std::vector<AvatarSim*> targets;
      if (!select(req->avatars, targets)) return;
      json reply = proto::make_reply("unsubscribed", id);
      reply["avatars"] = json::array();
      for (AvatarSim* a : targets)
        if (session.unsubscribe(a->id())) reply["avatars"].push_back(a->id());
      return session.send_json(reply);
    }
    case proto::RequestType::kSet: {
      AvatarSim* a = find(req->avatar);
      if (!a) return session.send_json(proto::make_error(id, "unknown_avatar", fmt::format("no avatar \"{}\"", req->avatar)));
      AvatarCommand c;
      c.avatar = a->id();
      if (req->clip) {
        const int clip = a->find_clip(*req->clip);
        if (clip < 0)
          return session.send_json(proto::make_error(id, "unknown_clip", fmt::format("avatar \"{}\" has no clip \"{}\"", a->name(), *req->clip)));
        c.clip = clip;
      }
      if (req->rate) c.set_rate = true, c.rate = *req->rate;
      if (req->paused) c.set_paused = true, c.paused = *req->paused;
      if (req->seek) c.seek = true, c.seek_time = *req->seek;
      if (!commands_.push(c)) return session.send_json(proto::make_error(id, "too_many_requests", "command queue full"));
      return session.send_json(proto::make_reply("ok", id));
    }
    case proto::RequestType::kStats: {
      json j = stats_json();
      if (id) j["id"] = *id;
      if (req->reset) {
        stats_.sr_ticks.store(0, std::memory_order_relaxed);
        stats_.reset_requested.store(true, std::memory_order_relaxed);
      }
      return session.send_json(j);
    }
  }
}

}  // namespace posecast::server
