#include "server/control_handler.h"

#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <cstdio>

#include <fmt/format.h>

#include "anim/gltf_import.h"
#include "posecast/version.h"
#include "proto/control.h"
#include "proto/handshake.h"
#include "server/peer.h"
#include "server/scene_editor.h"
#include "server/tick_loop.h"
#include "server/udp_channel.h"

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
                               ServerStats& stats, const MemoryBudget& memory, const TickLoop& tick, uint64_t server_id,
                               double window_s)
    : avatars_(avatars),
      commands_(commands),
      stats_(stats),
      memory_(memory),
      tick_(tick),
      server_id_(server_id),
      window_s_(window_s) {}

std::shared_ptr<const std::vector<std::byte>> ControlHandler::welcome_message() const {
  proto::Welcome w;
  w.tick_hz = uint16_t(tick_.hz());
  w.server_id = server_id_;
  w.server_time_us = uint64_t(
      std::chrono::duration_cast<std::chrono::microseconds>(TickLoop::Clock::now() - tick_.start_time()).count());
  w.tick = tick_.current_tick();
  w.server_name = version_line("posecast-server");
  auto bytes = std::make_shared<std::vector<std::byte>>(proto::measure(w));
  (void)proto::encode(w, *bytes);
  return bytes;
}

AvatarSim* ControlHandler::find(const std::string& key) const {
  for (const auto& a : avatars_)
    if (a && a->name() == key) return a.get();
  uint32_t id = 0;
  const auto [p, ec] = std::from_chars(key.data(), key.data() + key.size(), id);
  if (ec == std::errc() && p == key.data() + key.size() && id < avatars_.size()) return avatars_[id].get();
  return nullptr;
}

json ControlHandler::stats_json() const {
  // Before the counts: they are then those of that tick or a later one.
  const double last_tick_end = double(stats_.last_tick_end_us.load(std::memory_order_acquire)) / 1e6;
  const double uptime = std::chrono::duration<double>(TickLoop::Clock::now() - tick_.start_time()).count();
  auto r = [](const std::atomic<double>& v) { return v.load(std::memory_order_relaxed); };
  auto u = [](const std::atomic<uint64_t>& v) { return v.load(std::memory_order_relaxed); };
  json j = proto::make_reply("stats", std::nullopt);
  j["version"] = kVersion;
  j["git_commit"] = kGitCommit;
  j["uptime_s"] = uptime;
  j["last_tick_end_s"] = last_tick_end;
  j["tick_hz"] = tick_.hz();
  j["tick_threads"] = tick_.tick_threads();
  j["io_threads"] = io_threads_;
  j["ticks"] = u(stats_.ticks);
  j["tick_us_p50"] = r(stats_.tick_us_p50);
  j["tick_us_p99"] = r(stats_.tick_us_p99);
  j["tick_us_max"] = r(stats_.tick_us_max);
  j["tick_jitter_us_p99"] = r(stats_.tick_jitter_us_p99);
  j["late_ticks"] = u(stats_.late_ticks);
  j["skipped_ticks"] = u(stats_.skipped_ticks);
  j["tick_avatars_taken_over"] = u(stats_.tick_avatars_taken_over);
  j["avatars"] = live_avatar_count();
  j["clients"] = stats_.clients.load(std::memory_order_relaxed);
  j["frames_per_s"] = r(stats_.frames_per_s);
  j["bytes_per_s"] = r(stats_.bytes_per_s);
  j["dropped_frames"] = u(stats_.dropped_frames);
  j["lod"] = {{"tick_budget_us", r(stats_.lod_budget_us)},
              {"smoothed_tick_us", r(stats_.lod_smoothed_tick_us)},
              {"avatars_by_rate", {{"1", u(stats_.lod_avatars_by_rate[0])},
                                   {"2", u(stats_.lod_avatars_by_rate[1])},
                                   {"4", u(stats_.lod_avatars_by_rate[2])}}}};
  j["udp"] = {{"frames_sent", u(stats_.udp_frames_sent)},
              {"datagrams_sent", u(stats_.udp_datagrams_sent)},
              {"bytes_sent", u(stats_.udp_bytes_sent)},
              {"send_dropped", u(stats_.udp_send_dropped)},
              {"datagrams_received", u(stats_.udp_datagrams_received)},
              {"malformed", u(stats_.udp_malformed)},
              {"wrong_token", u(stats_.udp_wrong_token)},
              {"replayed", u(stats_.udp_replayed)}};
  j["nats"] = {{"connected", stats_.nats_connected.load(std::memory_order_relaxed)},
               {"published", u(stats_.nats_published)},
               {"published_bytes", u(stats_.nats_published_bytes)},
               {"queue_full", u(stats_.nats_queue_full)},
               {"disconnected_drops", u(stats_.nats_disconnected_drops)},
               {"relayed", u(stats_.nats_relayed)},
               {"relay_rejected", u(stats_.nats_relay_rejected)},
               {"slow_consumer", u(stats_.nats_slow_consumer)},
               {"errors", u(stats_.nats_errors)},
               {"disconnects", u(stats_.nats_disconnects)},
               {"reconnects", u(stats_.nats_reconnects)}};
  j["cpu_us_per_tick"] = r(stats_.cpu_us_per_tick);
  j["rss_bytes"] = resident_bytes();
  j["client_bytes"] = memory_.used;
  j["memory_budget_bytes"] = memory_.limit;
  j["window_s"] = window_s_;
  j["since_reset"] = {{"ticks", u(stats_.sr_ticks)},
                      {"tick_us_p50", r(stats_.sr_tick_us_p50)},
                      {"tick_us_p99", r(stats_.sr_tick_us_p99)},
                      {"tick_us_max", r(stats_.sr_tick_us_max)},
                      {"tick_jitter_us_p99", r(stats_.sr_jitter_us_p99)},
                      {"late_ticks", u(stats_.sr_late)},
                      {"skipped_ticks", u(stats_.sr_skipped)},
                      {"fanout_us_p50", r(stats_.sr_fanout_us_p50)},
                      {"fanout_us_p99", r(stats_.sr_fanout_us_p99)},
                      {"fanout_us_max", r(stats_.sr_fanout_us_max)}};
  return j;
}

void ControlHandler::handle(Peer& peer, std::string_view text) {
  proto::RequestFailure failure;
  auto req = proto::parse_request(text, &failure);
  if (!req) {
    // A well-framed but wrong request gets an error; the connection stays.
    const auto code = req.error() == proto::ProtoError::kBadJson ? "bad_json" : "bad_field";
    return peer.send_json(proto::make_error(failure.id, code, failure.why));
  }
  switch (req->type) {
    case proto::RequestType::kList: return on_list(peer, *req);
    case proto::RequestType::kSubscribe: return on_subscribe(peer, *req);
    case proto::RequestType::kUnsubscribe: return on_unsubscribe(peer, *req);
    case proto::RequestType::kSet: return on_set(peer, *req);
    case proto::RequestType::kStats: return on_stats(peer, *req);
    case proto::RequestType::kState: return on_state(peer, *req);
    case proto::RequestType::kAddAvatar:
    case proto::RequestType::kRemoveAvatar:
    case proto::RequestType::kReload: return on_scene_edit(peer, *req);
  }
}

void ControlHandler::on_scene_edit(Peer& peer, const proto::ControlRequest& req) {
  if (!editor_) return peer.send_json(proto::make_error(req.id, "scene_fixed", "this server's scene cannot change"));
  if (req.type == proto::RequestType::kAddAvatar) return editor_->add(peer, req);
  if (req.type == proto::RequestType::kRemoveAvatar) return editor_->remove(peer, req);
  editor_->reload(peer, req);
}

std::size_t ControlHandler::live_avatar_count() const {
  return std::size_t(std::count_if(avatars_.begin(), avatars_.end(), [](const auto& a) { return a != nullptr; }));
}

bool ControlHandler::select(Peer& peer, const proto::ControlRequest& req, std::vector<AvatarSim*>& out) const {
  if (req.avatars.all)
    for (const auto& a : avatars_)
      if (a) out.push_back(a.get());
  for (const std::string& name : req.avatars.names) {
    AvatarSim* a = find(name);
    if (!a) {
      peer.send_json(proto::make_error(req.id, "unknown_avatar", fmt::format("no avatar \"{}\"", name)));
      return false;
    }
    out.push_back(a);
  }
  return true;
}

void ControlHandler::on_list(Peer& peer, const proto::ControlRequest& req) const {
  peer.send_json(list_json(req.id, req.offset));
}

namespace {

// The layers of the avatar's last `set` (what it plays or fades to), as the request names them.
json layers_json(const AvatarSim& a) {
  json out = json::array();
  const AvatarCommand& c = a.requested_layers();
  for (std::size_t k = 0; k < c.layer_count; ++k) {
    const LayerCommand& l = c.layers[k];
    json e{{"clip", l.clip_index}, {"weight", l.weight}, {"additive", l.additive}};
    e["mask"] = l.mask >= 0 ? json(a.masks()[l.mask].name) : json(nullptr);
    out.push_back(std::move(e));
  }
  return out;
}

json mask_names(const AvatarSim& a) {
  json out = json::array();
  for (const NamedMask& m : a.masks()) out.push_back(m.name);
  return out;
}

}  // namespace

json ControlHandler::list_json(std::optional<int64_t> id, std::size_t offset) const {
  json reply = proto::make_reply("avatars", id);
  reply["avatars"] = json::array();
  reply["total"] = live_avatar_count();
  reply["offset"] = offset;
  if (!relay_scene_.empty()) reply["relay"] = relay_scene_;
  std::size_t bytes = 0, i = offset;
  // Offsets are ids: a removed avatar's id is skipped, never reused.
  for (; i < avatars_.size() && bytes < kListPageBytes; ++i) {
    if (!avatars_[i]) continue;
    const AvatarSim& a = *avatars_[i];
    json entry = {{"id", a.id()},
                  {"name", a.name()},
                  {"source", a.source()},
                  {"clip", a.current_clip.load(std::memory_order_relaxed)},
                  {"clips", a.clip_names()},
                  {"rate", a.current_rate.load(std::memory_order_relaxed)},
                  {"paused", a.current_paused.load(std::memory_order_relaxed)},
                  {"joints", a.joint_count()},
                  {"blended", a.current_blended.load(std::memory_order_relaxed)},
                  {"layers", layers_json(a)},
                  {"masks", mask_names(a)},
                  {"root_motion", anim::to_string(a.current_root_motion.load(std::memory_order_relaxed))}};
    // Where frames place the avatar (PROTOCOL.md §6): x, y, z, yaw.
    if (a.current_root_motion.load(std::memory_order_relaxed) != anim::RootMotionMode::kOff) {
      json world = json::array();
      for (const auto& v : a.current_world) world.push_back(v.load(std::memory_order_relaxed));
      entry["world"] = std::move(world);
    }
    // Level of detail (§4): the policy and the update rate it runs at now.
    const uint8_t lod = a.current_lod.load(std::memory_order_relaxed);
    entry["lod"] = lod == proto::kLodAuto ? json("auto") : json(lod);
    entry["update_rate"] = a.current_update_rate.load(std::memory_order_relaxed);
    entry["priority"] = a.priority();
    // A live avatar (PROTOCOL.md §6): "waiting" for its sender, "live", or "stale" (holding the last pose).
    if (const LiveState live = a.live_state.load(std::memory_order_relaxed); live != LiveState::kClip)
      entry["live"] = to_string(live);
    // Relayed from another server through NATS (PROTOCOL.md §13).
    if (a.relayed()) entry["relay"] = {{"server", a.relay_server()}, {"stale", a.relay_stale().load(std::memory_order_relaxed)}};
    bytes += entry.dump().size() + 1;
    reply["avatars"].push_back(std::move(entry));
  }
  reply["next"] = i < avatars_.size() ? json(i) : json(nullptr);
  return reply;
}

namespace {

json mixer_state_json(const MixerStateRecord& rec, const AvatarSim& a) {
  const anim::MixerState& m = rec.mixer;
  json slots = json::array();
  for (std::size_t k = 0; k < m.slot_count; ++k) {
    const anim::MixerSlotState& s = m.slots[k];
    json e{{"clip", s.clip_index}, {"additive", s.additive}, {"time", s.time}, {"from", s.from}, {"to", s.to},
           {"fade_elapsed", s.fade_elapsed}, {"fade_duration", s.fade_duration}};
    e["mask"] = s.mask_index >= 0 && std::size_t(s.mask_index) < a.masks().size() ? json(a.masks()[std::size_t(s.mask_index)].name) : json(nullptr);
    slots.push_back(std::move(e));
  }
  return {{"generation", rec.generation}, {"tick", rec.tick}, {"rate", m.rate}, {"rate_target", m.rate_target},
          {"rate_step_per_s", m.rate_step_per_s}, {"paused", m.paused},
          {"wrap", m.wrap == anim::WrapMode::kClamp ? "clamp" : "loop"}, {"slots", std::move(slots)}};
}

}  // namespace

json ControlHandler::state_json(std::optional<int64_t> id, const std::vector<AvatarSim*>& targets) const {
  json reply = proto::make_reply("state", id);
  reply["tick"] = tick_.current_tick();
  // The seconds one tick advances the mixer by, exactly as the tick loop computes them.
  reply["tick_seconds"] = std::chrono::duration<double>(
      std::chrono::duration_cast<TickLoop::Clock::duration>(std::chrono::duration<double>(1.0 / tick_.hz()))).count();
  reply["avatars"] = json::array();
  for (const AvatarSim* a : targets) {
    json entry{{"id", a->id()}, {"name", a->name()},
               {"root_motion", anim::to_string(a->current_root_motion.load(std::memory_order_relaxed))}};
    if (a->relayed() || a->live_state.load(std::memory_order_relaxed) != LiveState::kClip) {
      entry["history"] = json::array();  // no mixer plays it
      reply["avatars"].push_back(std::move(entry));
      continue;
    }
    std::vector<MixerStateRecord> records;
    for (std::size_t k = 0; k < kMixerStateHistory; ++k)
      if (auto rec = a->mixer_history().read(k)) records.push_back(*rec);
    std::sort(records.begin(), records.end(), [](const auto& x, const auto& y) { return x.generation < y.generation; });
    json history = json::array();
    for (const MixerStateRecord& rec : records) history.push_back(mixer_state_json(rec, *a));
    // The per-node weights of the masks these states use: the client has the file, not the scene.
    json masks = json::object();
    for (const MixerStateRecord& rec : records)
      for (std::size_t k = 0; k < rec.mixer.slot_count; ++k)
        if (const int32_t m = rec.mixer.slots[k].mask_index; m >= 0 && std::size_t(m) < a->masks().size())
          masks[a->masks()[std::size_t(m)].name] = a->masks()[std::size_t(m)].weights;
    entry["history"] = std::move(history);
    entry["masks"] = std::move(masks);
    reply["avatars"].push_back(std::move(entry));
  }
  return reply;
}

void ControlHandler::on_state(Peer& peer, const proto::ControlRequest& req) const {
  std::vector<AvatarSim*> targets;
  if (!select(peer, req, targets)) return;
  // Each avatar's entry is a few KiB: a request that would pass kMaxReplyBytes names fewer.
  if (targets.size() > kMaxStateAvatars)
    return peer.send_json(proto::make_error(req.id, "bad_field", fmt::format(
        "\"state\" names at most {} avatars per request", kMaxStateAvatars)));
  peer.send_json(state_json(req.id, targets));
}

void ControlHandler::on_subscribe(Peer& peer, const proto::ControlRequest& req) const {
  std::vector<AvatarSim*> targets;
  if (!select(peer, req, targets)) return;
  SubscriptionSet& subs = peer.subscriptions();
  if (subs.subscription_count() + targets.size() > kMaxSubscriptions)
    return peer.send_json(proto::make_error(req.id, "bad_field", "too many subscriptions"));
  const StreamKind kind = stream_kind(req.encoding, req.space);
  for (const AvatarSim* a : targets)
    if (!a->carries(kind))
      return peer.send_json(proto::make_error(req.id, "encoding_unavailable", fmt::format(
          "avatar \"{}\" is relayed and its publisher sends no {} {} frames", a->name(), to_string(req.encoding), to_string(req.space))));
  // UDP: the channel must be open and hold this peer (PROTOCOL.md §12).
  const uint64_t token = req.udp && udp_ && udp_->is_open() ? udp_->token_for(peer) : 0;
  if (req.udp && token == 0)
    return peer.send_json(proto::make_error(req.id, "udp_unavailable", "this server sends no UDP datagrams (--udp-port)"));
  // Budgets first, for the whole request: either every avatar is subscribed or none.
  const std::size_t cost = subs.subscribe_cost(targets, kind, req.udp);
  if (!subs.account().fits_client(cost))
    return peer.send_json(proto::make_error(req.id, "client_budget", fmt::format(
        "subscribing would hold {} more bytes for this client (holding {}, limit {})", cost, subs.account().held(),
        subs.account().limit())));
  if (!subs.account().fits_server(cost))
    return peer.send_json(proto::make_error(req.id, "memory_budget", fmt::format(
        "the server's memory budget ({} bytes) is reached; try again later", subs.account().server_limit())));
  json reply = proto::make_reply("subscribed", req.id);
  reply["avatars"] = json::array();
  for (AvatarSim* a : targets) reply["avatars"].push_back(a->id());
  // The token as hex text: JSON numbers are exact only up to 2^53.
  if (req.udp) reply["udp"] = {{"port", udp_->port()}, {"token", fmt::format("{:016x}", token)}};
  // The reply goes first, then each SKELETON, then frames (ordered queue).
  // Replying can close the peer (its limits): then nothing is subscribed.
  peer.send_json(reply);
  for (AvatarSim* a : targets) {
    if (peer.closed()) return;
    const auto added = subs.subscribe(*a, kind, req.rate_divisor, req.udp, req.fill);
    if (req.udp && added != SubscriptionSet::Subscribed::kClosed) udp_->track(token, *a);
    if (added == SubscriptionSet::Subscribed::kAdded || (added == SubscriptionSet::Subscribed::kUpdated && req.resend_skeleton))
      peer.send_bytes(a->skeleton_message());
  }
}

void ControlHandler::on_unsubscribe(Peer& peer, const proto::ControlRequest& req) const {
  std::vector<AvatarSim*> targets;
  if (!select(peer, req, targets)) return;
  json reply = proto::make_reply("unsubscribed", req.id);
  reply["avatars"] = json::array();
  for (AvatarSim* a : targets)
    if (peer.subscriptions().unsubscribe(a->id())) reply["avatars"].push_back(a->id());
  peer.send_json(reply);
}

void ControlHandler::on_set(Peer& peer, const proto::ControlRequest& req) const {
  AvatarSim* a = find(req.avatar);
  if (!a) return peer.send_json(proto::make_error(req.id, "unknown_avatar", fmt::format("no avatar \"{}\"", req.avatar)));
  if (a->relayed())
    return peer.send_json(proto::make_error(req.id, "relayed_avatar", fmt::format(
        "avatar \"{}\" is played by server \"{}\"; send `set` there", a->name(), a->relay_server())));
  AvatarCommand c;
  c.avatar = a->id();
  c.target = a;
  // A plain clip is one layer at weight 1.
  std::vector<proto::LayerRequest> layers;
  if (req.clip) layers.emplace_back().clip = *req.clip;
  if (req.layers) layers = *req.layers;
  c.set_layers = req.clip || req.layers;
  c.layer_count = uint8_t(layers.size());  // <= proto::kMaxLayers, checked by the parser
  for (std::size_t k = 0; k < layers.size(); ++k) {
    const proto::LayerRequest& l = layers[k];
    const int clip = a->find_clip(l.clip);
    if (clip < 0)
      return peer.send_json(proto::make_error(req.id, "unknown_clip",
                                              fmt::format("avatar \"{}\" has no clip \"{}\"", a->name(), l.clip)));
    LayerCommand& out = c.layers[k];
    out.clip_index = clip;
    out.weight = float(l.weight);
    out.additive = l.additive;
    out.clip = l.additive ? a->additive_clip(clip) : a->clip(clip);
    if (l.mask) {
      out.mask = int16_t(a->find_mask(*l.mask));
      if (out.mask < 0)
        return peer.send_json(proto::make_error(req.id, "unknown_mask",
                                                fmt::format("avatar \"{}\" has no mask \"{}\"", a->name(), *l.mask)));
    }
  }
  c.fade = req.fade.value_or(0);
  if (req.rate) c.set_rate = true, c.rate = *req.rate, c.rate_ramp = req.ramp.value_or(0);
  if (req.paused) c.set_paused = true, c.paused = *req.paused;
  if (req.seek) c.seek = true, c.seek_time = *req.seek;
  if (req.root_motion) c.set_root_motion = true, c.root_motion = *req.root_motion;
  if (req.lod) c.set_lod = true, c.lod = *req.lod;
  if (!commands_.push(c)) return peer.send_json(proto::make_error(req.id, "too_many_requests", "command queue full"));
  if (c.set_layers) a->requested_layers() = c;
  peer.send_json(proto::make_reply("ok", req.id));
}

void ControlHandler::on_stats(Peer& peer, const proto::ControlRequest& req) const {
  json j = stats_json();
  if (req.id) j["id"] = *req.id;
  if (req.reset) {
    stats_.sr_ticks.store(0, std::memory_order_relaxed);
    stats_.reset_requested.store(true, std::memory_order_relaxed);
    stats_.fanout_reset_requested.store(true, std::memory_order_relaxed);
  }
  peer.send_json(j);
}

}  // namespace posecast::server
