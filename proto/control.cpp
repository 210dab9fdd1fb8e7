#include "proto/control.h"

#include <cmath>

#include "proto/byte_io.h"
#include "proto/framing.h"

namespace posecast::proto {

using nlohmann::json;

namespace {

// True when no object or array in `text` lies deeper than kMaxJsonDepth (the
// top level being 1). nlohmann's parser keeps its own stack on the heap, but
// copying, comparing and dumping a tree recurse once per level, so a deep tree
// must never be built. Its parser callback sees the depth, yet returning false
// only discards that value and parsing goes on, giving a request with a field
// silently missing; this one pass fails the whole message instead, in O(n)
// with no recursion. It counts brackets outside strings as the parser's lexer
// does; on text that is not JSON the count can differ only after the first
// error, where the parser stops anyway.
bool nesting_within_limit(std::string_view text) {
  std::size_t depth = 0;
  bool in_string = false, escaped = false;
  for (const char c : text) {
    if (in_string) {
      if (escaped) escaped = false;
      else if (c == '\\') escaped = true;
      else if (c == '"') in_string = false;
    } else if (c == '"') {
      in_string = true;
    } else if (c == '[' || c == '{') {
      if (++depth > kMaxJsonDepth) return false;
    } else if ((c == ']' || c == '}') && depth > 0) {
      --depth;
    }
  }
  return true;
}

// The parsed object, or why the text is not one (for the error reply).
tl::expected<json, std::string> parse_object(std::string_view text, std::size_t max_bytes) {
  if (text.size() > max_bytes)
    return tl::unexpected("not a JSON object (longer than " + std::to_string(max_bytes) + " bytes)");
  if (!nesting_within_limit(text))
    return tl::unexpected("not a JSON object (nested deeper than " + std::to_string(kMaxJsonDepth) + " levels)");
  // No exceptions: a parse error gives a discarded value.
  json j = json::parse(text.begin(), text.end(), nullptr, false);
  if (!j.is_object()) return tl::unexpected(std::string("not a JSON object"));
  return j;  // moved (C++20 implicit move into the expected): never copy a tree
}

// The value of a JSON number that is an integer in [lo, hi]: an integer
// literal, or a number without fraction (2.0, 2e0), which is what many JSON
// writers emit for integers. The bounds stay within 2^53 so every double in
// range is an exact integer and the cast below cannot overflow.
template <int64_t lo, int64_t hi>
std::optional<int64_t> integer_in(const json& v) {
  static_assert(-kMaxRequestId <= lo && lo <= hi && hi <= kMaxRequestId, "doubles hold these bounds exactly");
  if (v.is_number_unsigned()) {
    const uint64_t u = v.get<uint64_t>();
    if (u > uint64_t(hi) || int64_t(u) < lo) return std::nullopt;
    return int64_t(u);
  }
  if (v.is_number_integer()) {
    const int64_t i = v.get<int64_t>();
    if (i < lo || i > hi) return std::nullopt;
    return i;
  }
  if (v.is_number_float()) {
    const double d = v.get<double>();  // finite: nlohmann parses no NaN or infinity
    if (!(d >= double(lo) && d <= double(hi)) || std::trunc(d) != d) return std::nullopt;
    return int64_t(d);
  }
  return std::nullopt;
}

// An avatar named by a string, or by its id as a decimal string.
std::optional<std::string> avatar_name(const json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (const auto id = integer_in<0, kMaxAvatarId>(v)) return std::to_string(*id);
  return std::nullopt;
}

// A clip named by a string, or by its index as a decimal string.
std::optional<std::string> clip_name(const json& v) {
  if (v.is_string()) return v.get<std::string>();
  if (const auto index = integer_in<0, kMaxClipIndex>(v)) return std::to_string(*index);
  return std::nullopt;
}

bool read_selector(const json& v, AvatarSelector& out) {
  out = {};
  if (v.is_string() && v.get_ref<const std::string&>() == "*") return out.all = true;
  if (auto name = avatar_name(v)) {
    out.names.push_back(std::move(*name));
    return true;
  }
  if (!v.is_array() || v.empty() || v.size() > kMaxSelectorNames) return false;
  for (const json& e : v) {
    if (e.is_string() && e.get_ref<const std::string&>() == "*") out.all = true;
    else if (auto name = avatar_name(e)) out.names.push_back(std::move(*name));
    else return false;
  }
  return true;
}

}  // namespace

Result<ControlRequest> parse_request(std::string_view text, RequestFailure* failure) {
  auto bad = [&](ProtoError e, std::string msg) {
    if (failure) failure->why = std::move(msg);
    return Fail(e);
  };
  try {
    const auto parsed = parse_object(text, kMaxControlBytes);
    if (!parsed) return bad(ProtoError::kBadJson, parsed.error());
    const json& j = *parsed;
    ControlRequest r;
    // The id first, so that an error about any other field can echo it.
    if (const auto id = j.find("id"); id != j.end()) {
      r.id = integer_in<-kMaxRequestId, kMaxRequestId>(*id);
      if (!r.id) return bad(ProtoError::kBadField, "\"id\" must be an integer in -(2^53-1)..2^53-1");
      if (failure) failure->id = r.id;
    }
    const auto type = j.find("type");
    if (type == j.end() || !type->is_string()) return bad(ProtoError::kBadField, "\"type\" must be a string");
    const std::string& t = type->get_ref<const std::string&>();
    if (t == "list") r.type = RequestType::kList;
    else if (t == "subscribe") r.type = RequestType::kSubscribe;
    else if (t == "unsubscribe") r.type = RequestType::kUnsubscribe;
    else if (t == "set") r.type = RequestType::kSet;
    else if (t == "stats") r.type = RequestType::kStats;
    else if (t == "state") r.type = RequestType::kState;
    else if (t == "add_avatar") r.type = RequestType::kAddAvatar;
    else if (t == "remove_avatar") r.type = RequestType::kRemoveAvatar;
    else if (t == "reload") r.type = RequestType::kReload;
    else return bad(ProtoError::kBadField, "unknown request type \"" + t + "\"");
    if (r.type == RequestType::kSubscribe || r.type == RequestType::kUnsubscribe || r.type == RequestType::kState) {
      if (const auto a = j.find("avatars"); a != j.end() && !read_selector(*a, r.avatars))
        return bad(ProtoError::kBadField, "\"avatars\" must be \"*\", a name, an id or a non-empty array of them");
    }
    if (r.type == RequestType::kSubscribe) {
      bool space_given = false;
      if (const auto e = j.find("encoding"); e != j.end()) {
        if (!e->is_string() || !parse_encoding(e->get_ref<const std::string&>(), r.encoding))
          return bad(ProtoError::kBadField, "\"encoding\" must be MAT43_F32, TRS_F32 or TRS_Q");
      }
      if (const auto s = j.find("space"); s != j.end()) {
        if (!s->is_string() || !parse_space(s->get_ref<const std::string&>(), r.space))
          return bad(ProtoError::kBadField, "\"space\" must be local, model or palette");
        space_given = true;
      }
      // CONVENTIONS.md 9: MAT43 defaults to palette, TRS encodings are local only.
      if (!space_given) r.space = r.encoding == Encoding::kMat43F32 ? Space::kPalette : Space::kLocal;
      if (!encoding_allows(r.encoding, r.space))
        return bad(ProtoError::kBadField, std::string(to_string(r.encoding)) + " carries local space only");
      if (const auto d = j.find("rate_divisor"); d != j.end()) {
        const auto divisor = integer_in<1, kMaxRateDivisor>(*d);
        if (!divisor) return bad(ProtoError::kBadField, "\"rate_divisor\" must be an integer in 1..240");
        r.rate_divisor = uint32_t(*divisor);
      }
      if (const auto k = j.find("resend_skeleton"); k != j.end()) {
        if (!k->is_boolean()) return bad(ProtoError::kBadField, "\"resend_skeleton\" must be true or false");
        r.resend_skeleton = k->get<bool>();
      }
      if (const auto k = j.find("udp"); k != j.end()) {
        if (!k->is_boolean()) return bad(ProtoError::kBadField, "\"udp\" must be true or false");
        r.udp = k->get<bool>();
        // Datagrams carry TRS_Q keyframes and deltas of its integers (PROTOCOL.md §12).
        if (r.udp && r.encoding != Encoding::kTrsQ) return bad(ProtoError::kBadField, "\"udp\" streams are TRS_Q");
      }
      if (const auto k = j.find("fill"); k != j.end()) {
        if (!k->is_boolean()) return bad(ProtoError::kBadField, "\"fill\" must be true or false");
        r.fill = k->get<bool>();
        // A UDP client's jitter buffer interpolates itself (§12); a divisor
        // asks for fewer frames, fill for one on every tick.
        if (r.fill && r.udp) return bad(ProtoError::kBadField, "\"fill\" is for TCP and WebSocket streams, not \"udp\"");
        if (r.fill && r.rate_divisor != 1) return bad(ProtoError::kBadField, "\"fill\" needs \"rate_divisor\" 1");
      }
    }
    if (r.type == RequestType::kSet) {
      const auto a = j.find("avatar");
      if (a == j.end()) return bad(ProtoError::kBadField, "\"avatar\" is required");
      auto name = avatar_name(*a);
      if (!name) return bad(ProtoError::kBadField, "\"avatar\" must be a name or an id");
      r.avatar = std::move(*name);
      if (const auto c = j.find("clip"); c != j.end()) {
        r.clip = clip_name(*c);
        if (!r.clip) return bad(ProtoError::kBadField, "\"clip\" must be a name or an index");
      }
      auto number = [&](const json& obj, const char* key, std::optional<double>& out) {
        const auto v = obj.find(key);
        if (v == obj.end()) return true;
        if (!v->is_number() || !std::isfinite(v->get<double>())) return false;
        out = v->get<double>();
        return true;
      };
      if (!number(j, "rate", r.rate) || (r.rate && std::fabs(*r.rate) > 1000))
        return bad(ProtoError::kBadField, "\"rate\" must be a finite number in -1000..1000");
      if (const auto l = j.find("layers"); l != j.end()) {
        if (r.clip) return bad(ProtoError::kBadField, "\"clip\" and \"layers\" exclude each other");
        const std::string want = "\"layers\" must be an array of at most " + std::to_string(kMaxLayers) +
                                 " objects {\"clip\": name or index, \"weight\": 0.." + std::to_string(int(kMaxLayerWeight)) +
                                 ", \"mask\": name, \"additive\": true or false}";
        if (!l->is_array() || l->size() > kMaxLayers) return bad(ProtoError::kBadField, want);
        r.layers.emplace();
        for (const json& e : *l) {
          if (!e.is_object() || !e.contains("clip")) return bad(ProtoError::kBadField, want);
          LayerRequest layer;
          auto clip = clip_name(e["clip"]);
          if (!clip) return bad(ProtoError::kBadField, want);
          layer.clip = std::move(*clip);
          std::optional<double> weight;
          if (!number(e, "weight", weight) || (weight && !(*weight >= 0 && *weight <= kMaxLayerWeight)))
            return bad(ProtoError::kBadField, want);
          if (weight) layer.weight = *weight;
          if (const auto m = e.find("mask"); m != e.end()) {
            if (!m->is_string()) return bad(ProtoError::kBadField, want);
            layer.mask = m->get<std::string>();
          }
          if (const auto a = e.find("additive"); a != e.end()) {
            if (!a->is_boolean()) return bad(ProtoError::kBadField, want);
            layer.additive = a->get<bool>();
          }
          r.layers->push_back(std::move(layer));
        }
      }
      if (!number(j, "fade", r.fade) || (r.fade && !(*r.fade >= 0 && *r.fade <= kMaxFadeSeconds)))
        return bad(ProtoError::kBadField, "\"fade\" must be a number of seconds in 0.." + std::to_string(int(kMaxFadeSeconds)));
      if (r.fade && !r.clip && !r.layers) return bad(ProtoError::kBadField, "\"fade\" needs \"clip\" or \"layers\"");
      if (!number(j, "ramp", r.ramp) || (r.ramp && !(*r.ramp >= 0 && *r.ramp <= kMaxRampSeconds)))
        return bad(ProtoError::kBadField, "\"ramp\" must be a number of seconds in 0.." + std::to_string(int(kMaxRampSeconds)));
      if (r.ramp && !r.rate) return bad(ProtoError::kBadField, "\"ramp\" needs \"rate\"");
      if (!number(j, "seek", r.seek)) return bad(ProtoError::kBadField, "\"seek\" must be a finite number of seconds");
      if (const auto p = j.find("paused"); p != j.end()) {
        if (!p->is_boolean()) return bad(ProtoError::kBadField, "\"paused\" must be true or false");
        r.paused = p->get<bool>();
      }
      if (const auto m = j.find("root_motion"); m != j.end()) {
        r.root_motion = m->is_string() ? anim::parse_root_motion_mode(m->get_ref<const std::string&>()) : std::nullopt;
        if (!r.root_motion) return bad(ProtoError::kBadField, "\"root_motion\" must be \"off\", \"in_place\" or \"apply\"");
      }
    }
    if (r.type == RequestType::kSet || r.type == RequestType::kAddAvatar) {
      if (const auto l = j.find("lod"); l != j.end()) {
        const auto rate = integer_in<1, kMaxLodRate>(*l);
        if (*l == "auto") r.lod = kLodAuto;
        else if (rate && is_lod_rate(uint64_t(*rate))) r.lod = uint8_t(*rate);
        else return bad(ProtoError::kBadField, "\"lod\" must be 1, 2, 4 or \"auto\"");
      }
    }
    if (r.type == RequestType::kList) {
      if (const auto o = j.find("offset"); o != j.end()) {
        if (!o->is_number_unsigned() || o->get<uint64_t>() > UINT32_MAX)
          return bad(ProtoError::kBadField, "\"offset\" must be a non-negative integer");
        r.offset = uint32_t(o->get<uint64_t>());
      }
    }
    if (r.type == RequestType::kAddAvatar || r.type == RequestType::kRemoveAvatar || r.type == RequestType::kReload) {
      const auto n = j.find("name");
      if (n == j.end() || !n->is_string() || n->get_ref<const std::string&>().empty() ||
          n->get_ref<const std::string&>().size() > kMaxAvatarNameBytes)
        return bad(ProtoError::kBadField, "\"name\" must be a string of 1.." + std::to_string(kMaxAvatarNameBytes) + " bytes");
      r.name = n->get<std::string>();
    }
    if (r.type == RequestType::kAddAvatar) {
      const auto f = j.find("file");
      const auto b = j.find("builtin");
      if ((f == j.end()) == (b == j.end())) return bad(ProtoError::kBadField, "one of \"file\" and \"builtin\" is required");
      if (f != j.end()) {
        if (!f->is_string() || f->get_ref<const std::string&>().empty() ||
            f->get_ref<const std::string&>().size() > kMaxAssetPathBytes ||
            f->get_ref<const std::string&>().find('\0') != std::string::npos)
          return bad(ProtoError::kBadField, "\"file\" must be a path of 1.." + std::to_string(kMaxAssetPathBytes) + " bytes");
        r.file = f->get<std::string>();
      } else {
        if (!b->is_string() || b->get_ref<const std::string&>() != "demo")
          return bad(ProtoError::kBadField, "\"builtin\" must be \"demo\"");
        r.builtin = b->get<std::string>();
      }
      if (const auto p = j.find("priority"); p != j.end()) {
        const auto priority = integer_in<-kMaxLodPriority, kMaxLodPriority>(*p);
        if (!priority) return bad(ProtoError::kBadField, "\"priority\" must be an integer in -" + std::to_string(kMaxLodPriority) + ".." +
                                                            std::to_string(kMaxLodPriority));
        r.priority = int32_t(*priority);
      }
    }
    if (r.type == RequestType::kStats) {
      if (const auto reset = j.find("reset"); reset != j.end()) {
        if (!reset->is_boolean()) return bad(ProtoError::kBadField, "\"reset\" must be true or false");
        r.reset = reset->get<bool>();
      }
    }
    return r;
  } catch (const std::exception& e) {  // defensive: nothing may escape to the caller
    return bad(ProtoError::kBadJson, e.what());
  }
}

std::string to_json_text(const ControlRequest& r) {
  static const char* kTypes[] = {"list", "subscribe", "unsubscribe", "set", "stats", "state", "add_avatar", "remove_avatar", "reload"};
  json j{{"type", kTypes[int(r.type)]}};
  if (r.id) j["id"] = *r.id;
  if (r.type == RequestType::kSubscribe || r.type == RequestType::kUnsubscribe || r.type == RequestType::kState) {
    if (r.avatars.all) j["avatars"] = "*";
    else j["avatars"] = r.avatars.names;
  }
  if (r.type == RequestType::kSubscribe) {
    j["encoding"] = std::string(to_string(r.encoding));
    j["space"] = std::string(to_string(r.space));
    j["rate_divisor"] = r.rate_divisor;
    if (r.resend_skeleton) j["resend_skeleton"] = true;
    if (r.udp) j["udp"] = true;
    if (r.fill) j["fill"] = true;
  }
  if (r.type == RequestType::kList && r.offset) j["offset"] = r.offset;
  if (r.type == RequestType::kSet) {
    j["avatar"] = r.avatar;
    if (r.clip) j["clip"] = *r.clip;
    if (r.layers) {
      j["layers"] = json::array();
      for (const LayerRequest& l : *r.layers) {
        json e{{"clip", l.clip}, {"weight", l.weight}};
        if (l.mask) e["mask"] = *l.mask;
        if (l.additive) e["additive"] = true;
        j["layers"].push_back(std::move(e));
      }
    }
    if (r.fade) j["fade"] = *r.fade;
    if (r.rate) j["rate"] = *r.rate;
    if (r.ramp) j["ramp"] = *r.ramp;
    if (r.paused) j["paused"] = *r.paused;
    if (r.seek) j["seek"] = *r.seek;
    if (r.root_motion) j["root_motion"] = anim::to_string(*r.root_motion);
  }
  if (r.lod) j["lod"] = *r.lod == kLodAuto ? json("auto") : json(*r.lod);
  if (r.type == RequestType::kStats && r.reset) j["reset"] = true;
  if (r.type == RequestType::kAddAvatar || r.type == RequestType::kRemoveAvatar || r.type == RequestType::kReload)
    j["name"] = r.name;
  if (r.file) j["file"] = *r.file;
  if (r.builtin) j["builtin"] = *r.builtin;
  if (r.priority) j["priority"] = *r.priority;
  return j.dump();
}

json make_error(std::optional<int64_t> id, std::string_view code, std::string_view message) {
  json j = make_reply("error", id);
  j["code"] = code;
  j["message"] = message;
  return j;
}

json make_reply(std::string_view type, std::optional<int64_t> id) {
  json j{{"type", type}};
  if (id) j["id"] = *id;
  return j;
}

Result<json> parse_reply(std::string_view text) {
  try {
    auto j = parse_object(text, kMaxReplyBytes);
    if (!j) return Fail(ProtoError::kBadJson);
    const auto t = j->find("type");
    if (t == j->end() || !t->is_string()) return Fail(ProtoError::kBadField);
    return Result<json>(std::move(*j));
  } catch (const std::exception&) {
    return Fail(ProtoError::kBadJson);
  }
}

Result<std::size_t> encode_control(std::string_view text, std::span<std::byte> out, std::size_t max_text_bytes) {
  if (text.size() > max_text_bytes) return Fail(ProtoError::kTooLarge);
  if (out.size() < kHeaderBytes + text.size()) return Fail(ProtoError::kTooLarge);
  ByteWriter w(out);
  write_header(w, MessageType::kControl, uint32_t(text.size()));
  w.bytes(text.data(), text.size());
  return w.size();
}

std::string_view control_text(std::span<const std::byte> body) {
  return {reinterpret_cast<const char*>(body.data()), body.size()};
}

}  // namespace posecast::proto
