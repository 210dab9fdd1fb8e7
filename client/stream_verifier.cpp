#include "client/stream_verifier.h"

#include <algorithm>
#include <cmath>
#include <numeric>
#include <span>

#include <fmt/format.h>

#include "proto/byte_io.h"
#include "proto/control.h"
#include "proto/framing.h"

namespace posecast::client {

namespace {

double percentile(std::vector<double> v, double p) {
  if (v.empty()) return 0;
  std::sort(v.begin(), v.end());
  return v[std::min(v.size() - 1, std::size_t(p * double(v.size() - 1) + 0.5))];
}

double max_element_error(const anim::Mat34& a, const anim::Mat34& b) {
  double e = 0;
  for (int k = 0; k < 12; ++k) e = std::max(e, double(std::fabs(a.m[k] - b.m[k])));
  return e;
}

// Largest |cos| between the basis vectors once each is normalised.
double orthogonality(const anim::Mat34& m) {
  anim::Vec3 c[3];
  for (int i = 0; i < 3; ++i) {
    c[i] = {m(0, i), m(1, i), m(2, i)};
    const float len = anim::length(c[i]);
    if (len > 0) c[i] = c[i] * (1.0f / len);
  }
  return std::max({std::fabs(anim::dot(c[0], c[1])), std::fabs(anim::dot(c[0], c[2])), std::fabs(anim::dot(c[1], c[2]))});
}

}  // namespace

std::optional<uint32_t> StreamVerifier::on_message(const Message& m, std::chrono::steady_clock::time_point arrival) {
  auto f = decoder_.handle(m);
  if (!f) {
    // Attribute a bad frame to its avatar when its header is readable.
    auto h = m.type == proto::MessageType::kPose ? proto::decode_pose_header(m.body) : proto::Result<proto::PoseHeader>(tl::unexpect, proto::ProtoError::kTruncated);
    const bool nan = f.error().proto == proto::ProtoError::kNonFinite;
    if (h && reports_.count(h->avatar_id)) {
      AvatarReport& r = reports_[h->avatar_id];
      (nan ? r.non_finite : r.decode_errors)++;
    } else {
      stream_errors_.push_back(f.error().message);
    }
    return std::nullopt;
  }
  if (m.type == proto::MessageType::kSkeleton) {
    uint32_t id = 0;
    proto::ByteReader(m.body).u32(id);  // decoded fine above, so the id is there
    const AvatarView& v = *decoder_.find(id);
    AvatarReport& r = reports_[id];
    r.id = id;
    r.name = v.skeleton.avatar_name;
    if (reference_) {
      auto ok = reference_->matches(v.skeleton);
      r.matches_reference = ok.has_value();
      if (!ok) stream_errors_.push_back(ok.error());
    }
    return std::nullopt;
  }
  if (!*f) return std::nullopt;
  AvatarReport& r = reports_[(*f)->header.avatar_id];
  check_frame(r, **f, arrival);
  encodings_[r.id] = (*f)->header.encoding;
  return r.id;
}

uint64_t StreamVerifier::frames(uint32_t avatar) const {
  auto it = reports_.find(avatar);
  return it == reports_.end() ? 0 : it->second.frames + it->second.non_finite + it->second.decode_errors;
}

void StreamVerifier::check_frame(AvatarReport& r, const DecodedFrame& f, std::chrono::steady_clock::time_point arrival) {
  const proto::PoseHeader& h = f.header;
  const AvatarView& v = *f.avatar;
  ++r.frames;
  if (r.last) {
    const int64_t step = proto::sequence_delta(h.sequence, r.last->sequence);
    // An interpolated frame repeats the sequence of the exact one before it.
    const bool fill_step = step == 0 && h.interpolated() && h.tick > r.last->tick;
    if (step <= 0 && !fill_step) ++r.backwards;
    else if (step > int64_t(divisor_)) r.gaps += step / int64_t(divisor_) - 1;
    const int64_t tick_step = int64_t(h.tick - r.last->tick);
    // Level of detail (PROTOCOL.md §6): an avatar at update rate r produces
    // a frame at most r ticks after its previous one, so frames of rate r
    // may be up to r ticks apart per sequence step; across a rate change
    // the frames between may have run at any rate up to the largest.
    const uint32_t rate = proto::pose_lod_rate(h.flags), last_rate = proto::pose_lod_rate(r.last->flags);
    const int64_t ticks_per_frame = rate == last_rate ? rate : proto::kMaxLodRate;
    const int64_t expected = (step > 0 ? step : int64_t(divisor_)) * ticks_per_frame;
    if (tick_step > expected) r.tick_skips += tick_step - expected;
    if (step == int64_t(divisor_) || fill_step) {
      // At a reduced rate the interval is the ticks between the frames (not
      // always r: phases move when rates change), so the jitter is measured
      // against that.
      const double period_ms = 1000.0 * double(rate == 1 && last_rate == 1 ? divisor_ : uint64_t(std::max<int64_t>(tick_step, 1))) / hz_;
      const double dt_ms = std::chrono::duration<double, std::milli>(arrival - r.last_arrival).count();
      r.jitter_ms.push_back(std::fabs(dt_ms - period_ms));
    }
  }
  if (h.root_moved()) {
    ++r.root_moved_frames;
    const int64_t ticks = r.last_root_moved ? int64_t(h.tick - r.last_root_moved->tick) : 0;
    if (ticks > 0) {
      const proto::WorldTransform& a = r.last_root_moved->world;
      const double dx = double(h.world.translation.x) - double(a.translation.x);
      const double dz = double(h.world.translation.z) - double(a.translation.z);
      const double speed = std::sqrt(dx * dx + dz * dz) * hz_ / double(ticks);
      r.max_world_speed_mps = std::max(r.max_world_speed_mps, speed);
      if (speed > thresholds_.max_world_speed_mps) ++r.world_jumps;
    }
    r.last_root_moved = h;
  } else {
    r.last_root_moved.reset();
  }
  r.last = h;
  r.last_arrival = arrival;

  const bool trs = h.encoding != proto::Encoding::kMat43F32;
  if (trs) {
    for (std::size_t i = 0; i < h.count; ++i)
      r.max_unit_error = std::max(r.max_unit_error, double(std::fabs(anim::length(v.locals[i].rotation) - 1.0f)));
  } else if (h.space == proto::Space::kLocal) {
    for (std::size_t i = 0; i < h.count; ++i) {
      r.max_orthogonality = std::max(r.max_orthogonality, orthogonality(v.matrices[i]));
      const anim::Mat34 back = anim::matrix_from_transform(anim::decompose(v.matrices[i]));
      r.max_recompose_error = std::max(r.max_recompose_error, max_element_error(back, v.matrices[i]));
    }
  }
  // A live frame (a VMC sender's pose) was not sampled from a clip, and a
  // blended one (PROTOCOL.md §6 flags) not from its `clip` alone: every other
  // check applies, and a blended frame waits for the server's mixer state
  // (check_blended) to be compared with the same blend run here.
  check_fill(r, h, trs ? v.locals : std::span<const anim::Transform>());
  if (h.interpolated()) return;  // its clip and sample time are its exact frame's
  if (h.clip == proto::kLiveClip) ++r.live_frames;
  const bool blended = (h.flags & proto::kPoseFlagBlended) != 0;
  if (blended) ++r.blended_frames;
  if (!reference_ || !r.matches_reference || h.clip == proto::kLiveClip) return;
  if (blended) {
    if (r.held.size() >= kMaxHeldBlendedFrames) {
      ++r.blended_unverified;
      return;
    }
    AvatarReport::HeldFrame& held = r.held.emplace_back();
    held.header = h;
    held.locals.assign(v.locals.begin(), v.locals.end());
    held.palette.assign(v.palette.begin(), v.palette.end());
    if (v.has_joint_models) held.joint_models.assign(v.joint_models.begin(), v.joint_models.end());
    return;
  }
  ++r.checked;
  const std::span<const anim::Mat34> joint_models = v.has_joint_models ? std::span<const anim::Mat34>(v.joint_models)
                                                                       : std::span<const anim::Mat34>();
  compare(r, h, v.locals, v.palette, joint_models, reference_->sample(h.clip, h.sample_time, h.root_moved()));
}

void StreamVerifier::check_fill(AvatarReport& r, const proto::PoseHeader& h, std::span<const anim::Transform> locals) {
  if (h.interpolated()) {
    ++r.interpolated_frames;
    if (locals.empty() || !r.fill_from || r.fill_from->sequence != h.sequence || r.fill_pending.size() + 1 >= proto::kMaxLodRate) {
      ++r.interpolated_unverified;
      return;
    }
    AvatarReport::FillFrame& f = r.fill_pending.emplace_back();
    f.tick = h.tick;
    f.sequence = h.sequence;
    f.locals.assign(locals.begin(), locals.end());
    return;
  }
  if (!r.fill_pending.empty()) {
    const AvatarReport::FillFrame& a = *r.fill_from;
    // Interpolated towards the update planned r ticks on; a `set` or a
    // skipped tick in between made another one (PROTOCOL.md §6).
    if (locals.size() != a.locals.size() || proto::sequence_delta(h.sequence, a.sequence) != 1 || h.tick - a.tick != a.rate) {
      r.interpolated_unverified += r.fill_pending.size();
    } else {
      for (const AvatarReport::FillFrame& f : r.fill_pending) {
        const float u = float(double(f.tick - a.tick) / double(h.tick - a.tick));
        for (std::size_t i = 0; i < locals.size(); ++i) {
          const anim::Quat q = anim::nlerp(a.locals[i].rotation, locals[i].rotation, u);
          const anim::Vec3 t = anim::lerp(a.locals[i].translation, locals[i].translation, u);
          r.max_fill_rotation_deg = std::max(r.max_fill_rotation_deg,
                                             double(anim::angle_between(f.locals[i].rotation, q)) * 180.0 / anim::kPi);
          r.max_fill_translation_mm = std::max(r.max_fill_translation_mm, double(anim::length(f.locals[i].translation - t)) * 1000.0);
        }
        ++r.interpolated_checked;
      }
    }
    r.fill_pending.clear();
  }
  if (locals.empty()) return r.fill_from.reset();
  if (!r.fill_from) r.fill_from.emplace();
  r.fill_from->tick = h.tick;
  r.fill_from->sequence = h.sequence;
  r.fill_from->rate = proto::pose_lod_rate(h.flags);
  r.fill_from->locals.assign(locals.begin(), locals.end());
}

void StreamVerifier::compare(AvatarReport& r, const proto::PoseHeader& h, std::span<const anim::Transform> locals,
                             std::span<const anim::Mat34> palette, std::span<const anim::Mat34> joint_models,
                             const anim::SkeletonPose& ref) {
  r.compared = true;
  const anim::Skeleton& sk = reference_->skeleton();
  if (h.space == proto::Space::kLocal) {
    for (std::size_t i = 0; i < h.count && i < locals.size(); ++i) {
      r.max_rotation_deg = std::max(r.max_rotation_deg, double(anim::angle_between(locals[i].rotation, ref.locals[i].rotation)) * 180.0 / anim::kPi);
      r.max_translation_mm = std::max(r.max_translation_mm, double(anim::length(locals[i].translation - ref.locals[i].translation)) * 1000.0);
    }
  }
  for (std::size_t j = 0; j < sk.joint_count(); ++j) {
    if (j < palette.size()) r.max_matrix_error = std::max(r.max_matrix_error, max_element_error(palette[j], ref.palette[j]));
    if (j < joint_models.size()) {
      const anim::Mat34& m = ref.models[sk.joint_nodes[j]];
      r.max_matrix_error = std::max(r.max_matrix_error, max_element_error(joint_models[j], m));
      if (h.space != proto::Space::kLocal) {
        const anim::Vec3 dt{joint_models[j](0, 3) - m(0, 3), joint_models[j](1, 3) - m(1, 3), joint_models[j](2, 3) - m(2, 3)};
        r.max_translation_mm = std::max(r.max_translation_mm, double(anim::length(dt)) * 1000.0);
      }
    }
  }
}

std::vector<uint32_t> StreamVerifier::avatars_with_blended_frames() const {
  std::vector<uint32_t> out;
  for (const auto& [id, r] : reports_)
    if (!r.held.empty()) out.push_back(id);
  return out;
}

namespace {

// A number field of a `state` entry, or nullopt when absent or not a finite number.
std::optional<double> number_field(const nlohmann::json& j, const char* key) {
  const auto it = j.find(key);
  if (it == j.end() || !it->is_number()) return std::nullopt;
  const double v = it->get<double>();
  return std::isfinite(v) ? std::optional<double>(v) : std::nullopt;
}

struct RecordedState {
  uint64_t generation = 0, tick = 0;
  anim::MixerState mixer;
  std::array<std::string, anim::kMaxMixerSlots> masks;  // empty: every node
};

tl::expected<RecordedState, std::string> parse_state(const nlohmann::json& j, std::size_t clip_count) {
  auto bad = [](std::string why) { return tl::unexpected("state reply: " + why); };
  if (!j.is_object()) return bad("a history entry is not an object");
  RecordedState out;
  const auto generation = j.find("generation"), tick = j.find("tick");
  if (generation == j.end() || !generation->is_number_unsigned() || tick == j.end() || !tick->is_number_unsigned())
    return bad("\"generation\" and \"tick\" must be non-negative integers");
  out.generation = generation->get<uint64_t>();
  out.tick = tick->get<uint64_t>();
  anim::MixerState& m = out.mixer;
  const auto rate = number_field(j, "rate"), target = number_field(j, "rate_target"), step = number_field(j, "rate_step_per_s");
  if (!rate || !target || !step) return bad("\"rate\", \"rate_target\" and \"rate_step_per_s\" must be finite numbers");
  m.rate = *rate, m.rate_target = *target, m.rate_step_per_s = *step;
  const auto paused = j.find("paused"), wrap = j.find("wrap"), slots = j.find("slots");
  if (paused == j.end() || !paused->is_boolean()) return bad("\"paused\" must be true or false");
  m.paused = paused->get<bool>();
  if (wrap == j.end() || !wrap->is_string() || (*wrap != "loop" && *wrap != "clamp")) return bad("\"wrap\" must be loop or clamp");
  m.wrap = *wrap == "clamp" ? anim::WrapMode::kClamp : anim::WrapMode::kLoop;
  if (slots == j.end() || !slots->is_array() || slots->size() > anim::kMaxMixerSlots)
    return bad(fmt::format("\"slots\" must be an array of at most {}", anim::kMaxMixerSlots));
  for (const nlohmann::json& e : *slots) {
    if (!e.is_object()) return bad("a slot is not an object");
    anim::MixerSlotState& s = m.slots[m.slot_count];
    const auto clip = e.find("clip"), additive = e.find("additive"), mask = e.find("mask");
    if (clip == e.end() || !clip->is_number_unsigned() || (clip_count > 0 && clip->get<uint64_t>() >= clip_count) ||
        (clip_count == 0 && clip->get<uint64_t>() != 0))
      return bad("a slot's \"clip\" is not a clip of the file");
    s.clip_index = int32_t(clip->get<uint64_t>());
    if (additive == e.end() || !additive->is_boolean()) return bad("a slot's \"additive\" must be true or false");
    s.additive = additive->get<bool>();
    if (mask == e.end() || !(mask->is_null() || mask->is_string())) return bad("a slot's \"mask\" must be a name or null");
    if (mask->is_string()) out.masks[m.slot_count] = mask->get<std::string>();
    const auto time = number_field(e, "time"), from = number_field(e, "from"), to = number_field(e, "to"),
               elapsed = number_field(e, "fade_elapsed"), duration = number_field(e, "fade_duration");
    if (!time || !from || !to || !elapsed || !duration) return bad("a slot's numbers must be finite");
    s.time = *time, s.from = float(*from), s.to = float(*to), s.fade_elapsed = *elapsed, s.fade_duration = *duration;
    ++m.slot_count;
  }
  return out;
}

}  // namespace

void StreamVerifier::check_blended(const nlohmann::json& reply) {
  const auto fail = [&](std::string why) {
    stream_errors_.push_back(std::move(why));
    for (auto& [id, r] : reports_) r.blended_unverified += r.held.size(), r.held.clear();
  };
  if (!reply.is_object() || reply.value("type", "") != "state") return fail("the server's `state` reply is missing or not one");
  const auto tick_seconds = number_field(reply, "tick_seconds");
  const auto avatars = reply.find("avatars");
  if (!tick_seconds || !(*tick_seconds > 0) || avatars == reply.end() || !avatars->is_array())
    return fail("state reply: \"tick_seconds\" must be positive and \"avatars\" an array");
  for (const nlohmann::json& entry : *avatars) {
    if (!entry.is_object() || !entry.contains("id") || !entry["id"].is_number_unsigned()) return fail("state reply: an avatar has no id");
    auto it = reports_.find(uint32_t(entry["id"].get<uint64_t>()));
    if (it == reports_.end()) continue;
    if (auto ok = check_blended_avatar(it->second, entry, *tick_seconds); !ok) return fail(ok.error());
  }
  for (auto& [id, r] : reports_) r.blended_unverified += r.held.size(), r.held.clear();
}

tl::expected<void, std::string> StreamVerifier::check_blended_avatar(AvatarReport& r, const nlohmann::json& entry,
                                                                     double tick_seconds) {
  const auto history = entry.find("history");
  if (history == entry.end() || !history->is_array()) return tl::unexpected(std::string("state reply: an avatar has no \"history\""));
  std::vector<RecordedState> states;
  for (const nlohmann::json& e : *history) {
    auto s = parse_state(e, reference_->clip_count());
    if (!s) return tl::unexpected(s.error());
    states.push_back(std::move(*s));
  }
  std::sort(states.begin(), states.end(), [](const auto& a, const auto& b) { return a.generation < b.generation; });
  // The masks the states name, by name: the per-node weights the server blends with.
  std::map<std::string, std::vector<float>> masks;
  const std::size_t nodes = reference_->skeleton().node_count();
  if (const auto m = entry.find("masks"); m != entry.end()) {
    if (!m->is_object()) return tl::unexpected(std::string("state reply: \"masks\" must be an object"));
    for (const auto& [name, weights] : m->items()) {
      if (!weights.is_array() || weights.size() != nodes) return tl::unexpected(fmt::format("state reply: mask \"{}\" is not {} weights", name, nodes));
      std::vector<float>& w = masks[name];
      for (const nlohmann::json& x : weights) {
        if (!x.is_number() || !std::isfinite(x.get<double>()) || x.get<double>() < 0)
          return tl::unexpected(fmt::format("state reply: mask \"{}\" has a weight that is not a non-negative number", name));
        w.push_back(x.get<float>());
      }
    }
  }
  anim::Mixer mixer(nodes, reference_->skeleton().rest_pose);
  const RecordedState* current = nullptr;
  uint64_t mixer_tick = 0;
  // The frame the mixer stands at, when it does: from there to the frame of
  // the next sequence the server made one update, which moved its mixer in
  // one step of the ticks between (PROTOCOL.md §4 "Mixer state": a skipped
  // tick, a reduced level of detail); a ramping rate makes that differ from
  // one step per tick.
  std::optional<uint32_t> mixer_sequence;
  for (const AvatarReport::HeldFrame& f : r.held) {
    const uint64_t t = f.header.tick;
    // The newest state recorded at or before the frame's tick, if no change after it went unrecorded.
    const RecordedState* s = nullptr;
    std::size_t k = 0;
    for (; k < states.size() && states[k].tick <= t; ++k) s = &states[k];
    const bool next_known = k == states.size() || (s && states[k].generation == s->generation + 1);
    if (!s || !next_known || t - s->tick > kMaxReplayTicks) {
      ++r.blended_unverified;
      continue;
    }
    if (s != current || t < mixer_tick) {
      std::array<anim::MixerLayer, anim::kMaxMixerSlots> layers;
      for (std::size_t i = 0; i < s->mixer.slot_count; ++i) {
        const anim::MixerSlotState& slot = s->mixer.slots[i];
        layers[i].clip = &reference_->clip(slot.clip_index, slot.additive);
        if (!s->masks[i].empty()) {
          const auto m = masks.find(s->masks[i]);
          if (m == masks.end()) return tl::unexpected(fmt::format("state reply: mask \"{}\" is used but not given", s->masks[i]));
          layers[i].mask = m->second;
        }
      }
      if (!mixer.restore(s->mixer, {layers.data(), s->mixer.slot_count}))
        return tl::unexpected(std::string("state reply: a mixer state the mixer refuses"));
      current = s;
      mixer_tick = s->tick;
      mixer_sequence.reset();
    }
    if (mixer_sequence && t > mixer_tick && proto::sequence_delta(f.header.sequence, *mixer_sequence) == 1) {
      mixer.advance(double(t - mixer_tick) * tick_seconds);  // as AvatarSim::update
      mixer_tick = t;
    }
    // Otherwise the server's updates in between are not known: one per tick,
    // as the server's tick loop makes them when it skips none.
    for (; mixer_tick < t; ++mixer_tick) mixer.advance(tick_seconds);
    mixer_sequence = f.header.sequence;
    const anim::SkeletonPose* pose = nullptr;
    if (!reference_->evaluate(mixer, pose, f.header.root_moved())) return tl::unexpected(std::string("the local blend failed"));
    compare(r, f.header, f.locals, f.palette, f.joint_models, *pose);
    ++r.blended_checked;
  }
  r.held.clear();
  return {};
}

void StreamVerifier::begin_epoch() {
  ++reconnects_;
  // A new server numbers sequences and ticks afresh and describes its avatars
  // again; comparing across the break would report gaps that are not drops.
  for (auto& [id, r] : reports_) {
    r.last.reset();
    r.last_root_moved.reset();
    // The next server's `state` speaks of its own ticks, not these.
    r.blended_unverified += r.held.size();
    r.held.clear();
  }
  decoder_.avatars().clear();
}

void StreamVerifier::clear_jitter_samples() {
  for (auto& [id, r] : reports_) r.jitter_ms.clear();
}

VerifyThresholds StreamVerifier::thresholds_for(const AvatarReport& r) const {
  VerifyThresholds t = thresholds_;
  const double period_ms = 1000.0 * divisor_ / hz_;
  if (t.max_jitter_mean_ms < 0) t.max_jitter_mean_ms = period_ms / 4;
  if (t.max_jitter_p99_ms < 0) t.max_jitter_p99_ms = period_ms;
  auto enc = encodings_.find(r.id);
  const bool quantized = enc != encodings_.end() && enc->second == proto::Encoding::kTrsQ;
  if (t.max_rotation_deg < 0) t.max_rotation_deg = quantized ? 0.01 : 0.001;
  if (t.max_matrix_error < 0) t.max_matrix_error = quantized ? 1e-3 : 1e-4;
  if (t.max_translation_mm < 0) {
    t.max_translation_mm = 0.01;
    const AvatarView* v = decoder_.find(r.id);
    if (quantized && v) {  // half a fixed-point step on the widest axis (PROTOCOL.md), plus float slack
      const auto& q = v->skeleton.quantization;
      const double range = std::max({q.translation_max.x - q.translation_min.x, q.translation_max.y - q.translation_min.y,
                                     q.translation_max.z - q.translation_min.z});
      t.max_translation_mm = range / double((1u << q.translation_bits) - 1) / 2 * 1000.0 * std::sqrt(3.0) * 1.01 + 1e-3;
    }
  }
  return t;
}

VerifyReport StreamVerifier::finish(std::size_t expected_frames) const {
  VerifyReport rep;
  rep.reconnects = reconnects_;
  auto fail = [&](std::string s) {
    rep.passed = false;
    rep.failures.push_back(std::move(s));
  };
  for (const auto& e : stream_errors_) fail(e);
  if (reports_.empty()) fail("no avatar was streamed");
  for (const auto& [id, r0] : reports_) {
    AvatarReport r = r0;
    r.jitter_mean_ms = r.jitter_ms.empty() ? 0 : std::accumulate(r.jitter_ms.begin(), r.jitter_ms.end(), 0.0) / double(r.jitter_ms.size());
    r.jitter_p99_ms = percentile(r.jitter_ms, 0.99);
    r.blended_unverified += r.held.size();  // no `state` reply was given for them
    r.held.clear();
    const VerifyThresholds t = thresholds_for(r);
    const std::string who = fmt::format("avatar {} \"{}\"", r.id, r.name);
    if (r.frames < expected_frames) fail(fmt::format("{}: {} of {} frames before the timeout", who, r.frames, expected_frames));
    if (r.gaps > t.max_gaps) fail(fmt::format("{}: {} missing frames (sequence gaps; allowed {})", who, r.gaps, t.max_gaps));
    if (r.backwards) fail(fmt::format("{}: {} frames out of order or repeated", who, r.backwards));
    if (r.tick_skips > t.max_tick_skips) fail(fmt::format("{}: server skipped {} ticks (allowed {})", who, r.tick_skips, t.max_tick_skips));
    if (r.non_finite) fail(fmt::format("{}: {} frames with NaN or infinite values", who, r.non_finite));
    if (r.decode_errors) fail(fmt::format("{}: {} frames failed to decode", who, r.decode_errors));
    if (r.jitter_mean_ms > t.max_jitter_mean_ms)
      fail(fmt::format("{}: arrival jitter mean {:.2f} ms > {:.2f} ms", who, r.jitter_mean_ms, t.max_jitter_mean_ms));
    if (r.jitter_p99_ms > t.max_jitter_p99_ms)
      fail(fmt::format("{}: arrival jitter p99 {:.2f} ms > {:.2f} ms", who, r.jitter_p99_ms, t.max_jitter_p99_ms));
    if (r.max_unit_error > t.max_unit_error) fail(fmt::format("{}: quaternion length off by {:.2e}", who, r.max_unit_error));
    if (r.max_orthogonality > t.max_orthogonality)
      fail(fmt::format("{}: local matrix basis not orthogonal (|cos| {:.2e})", who, r.max_orthogonality));
    if (r.max_recompose_error > t.max_recompose_error)
      fail(fmt::format("{}: decompose -> recompose error {:.2e}", who, r.max_recompose_error));
    if (r.world_jumps)
      fail(fmt::format("{}: world position jumped {} times (up to {:.1f} m/s > {:.1f}: a snap back?)", who, r.world_jumps,
                       r.max_world_speed_mps, t.max_world_speed_mps));
    if (r.max_fill_rotation_deg > 2 * t.max_rotation_deg)
      fail(fmt::format("{}: interpolated frames differ from their exact frames' interpolation by {:.4f} deg (> {:.4f})", who,
                       r.max_fill_rotation_deg, 2 * t.max_rotation_deg));
    if (r.max_fill_translation_mm > 2 * t.max_translation_mm)
      fail(fmt::format("{}: interpolated frames differ from their exact frames' interpolation by {:.4f} mm (> {:.4f})", who,
                       r.max_fill_translation_mm, 2 * t.max_translation_mm));
    if (r.compared) {
      if (r.max_rotation_deg > t.max_rotation_deg)
        fail(fmt::format("{}: rotation differs from the file by {:.4f} deg (> {:.4f})", who, r.max_rotation_deg, t.max_rotation_deg));
      if (r.max_translation_mm > t.max_translation_mm)
        fail(fmt::format("{}: translation differs from the file by {:.4f} mm (> {:.4f})", who, r.max_translation_mm, t.max_translation_mm));
      if (r.max_matrix_error > t.max_matrix_error)
        fail(fmt::format("{}: matrices differ from the file by {:.2e} (> {:.2e})", who, r.max_matrix_error, t.max_matrix_error));
    }
    rep.avatars.push_back(std::move(r));
  }
  return rep;
}

nlohmann::json VerifyReport::to_json() const {
  nlohmann::json j{{"passed", passed}, {"failures", failures}, {"reconnects", reconnects}, {"avatars", nlohmann::json::array()}};
  for (const auto& r : avatars) {
    nlohmann::json a{{"id", r.id}, {"name", r.name}, {"frames", r.frames}, {"gaps", r.gaps}, {"tick_skips", r.tick_skips},
                     {"non_finite_frames", r.non_finite}, {"decode_errors", r.decode_errors}, {"live_frames", r.live_frames},
                     {"checked", r.checked}, {"blended_frames", r.blended_frames},
                     {"blended_checked", r.blended_checked}, {"blended_unverified", r.blended_unverified},
                     {"interpolated_frames", r.interpolated_frames}, {"interpolated_checked", r.interpolated_checked},
                     {"interpolated_unverified", r.interpolated_unverified},
                     {"max_fill_rotation_error_deg", r.max_fill_rotation_deg},
                     {"max_fill_translation_error_mm", r.max_fill_translation_mm},
                     {"root_moved_frames", r.root_moved_frames}, {"world_jumps", r.world_jumps},
                     {"max_world_speed_mps", r.max_world_speed_mps},
                     {"jitter_mean_ms", r.jitter_mean_ms}, {"jitter_p99_ms", r.jitter_p99_ms},
                     {"max_quat_unit_error", r.max_unit_error}, {"max_local_orthogonality", r.max_orthogonality},
                     {"max_recompose_error", r.max_recompose_error}};
    if (r.compared) {
      a["max_rotation_error_deg"] = r.max_rotation_deg;
      a["max_translation_error_mm"] = r.max_translation_mm;
      a["max_matrix_error"] = r.max_matrix_error;
    }
    j["avatars"].push_back(a);
  }
  return j;
}

std::string VerifyReport::to_text() const {
  std::string s;
  for (const auto& r : avatars) {
    s += fmt::format("{:<12} frames {:5}  gaps {}  tick skips {}  jitter mean {:.2f} ms p99 {:.2f} ms  |q|-1 {:.1e}", r.name,
                     r.frames, r.gaps, r.tick_skips, r.jitter_mean_ms, r.jitter_p99_ms, r.max_unit_error);
    if (r.live_frames) s += fmt::format("  live {}", r.live_frames);
    if (r.blended_frames)
      s += fmt::format("  blended {} (checked {}, unverified {})", r.blended_frames, r.blended_checked, r.blended_unverified);
    if (r.interpolated_frames)
      s += fmt::format("  interpolated {} (checked {}, unverified {}; rot {:.4f} deg, trans {:.4f} mm)", r.interpolated_frames,
                       r.interpolated_checked, r.interpolated_unverified, r.max_fill_rotation_deg, r.max_fill_translation_mm);
    if (r.root_moved_frames)
      s += fmt::format("  root moved {} (max {:.2f} m/s, jumps {})", r.root_moved_frames, r.max_world_speed_mps, r.world_jumps);
    if (r.compared)
      s += fmt::format("  vs file: rot {:.4f} deg, trans {:.4f} mm, matrix {:.1e}", r.max_rotation_deg, r.max_translation_mm,
                       r.max_matrix_error);
    s += "\n";
  }
  if (reconnects) s += fmt::format("reconnects {} (each starts a new stream: gaps and jitter are not counted across it)\n", reconnects);
  for (const auto& f : failures) s += "FAIL: " + f + "\n";
  s += passed ? "verify: PASS\n" : "verify: FAIL\n";
  return s;
}

}  // namespace posecast::client
