// CONTROL parsing: valid requests, defaults from CONVENTIONS.md 9, wrong types
// as errors, unknown fields ignored, and garbage never throws.
#include <pthread.h>

#include <functional>
#include <random>

#include <gtest/gtest.h>

#include "proto/control.h"
#include "proto/framing.h"

using namespace posecast::proto;

TEST(Control, SubscribeDefaultsAndFields) {
  auto r = parse_request(R"({"type":"subscribe"})");
  ASSERT_TRUE(r);
  EXPECT_TRUE(r->avatars.all);
  EXPECT_EQ(r->encoding, Encoding::kTrsQ);  // a client that names no encoding gets TRS_Q
  EXPECT_EQ(r->space, Space::kLocal);
  r = parse_request(R"({"type":"subscribe","id":7,"avatars":["demo-1",2],"encoding":"MAT43_F32","rate_divisor":3,"future":{"x":1}})");
  ASSERT_TRUE(r);
  EXPECT_EQ(*r->id, 7);
  EXPECT_EQ(r->avatars.names, (std::vector<std::string>{"demo-1", "2"}));
  EXPECT_EQ(r->space, Space::kPalette);  // MAT43 defaults to palette
  EXPECT_EQ(r->rate_divisor, 3u);
  r = parse_request(R"({"type":"subscribe","encoding":"MAT43_F32","space":"model"})");
  EXPECT_EQ(r->space, Space::kModel);
  EXPECT_FALSE(r->fill);
  r = parse_request(R"({"type":"subscribe","fill":true})");
  ASSERT_TRUE(r);
  EXPECT_TRUE(r->fill);
}

TEST(Control, SetListStatsUnsubscribe) {
  auto r = parse_request(R"({"type":"set","avatar":"demo-0","clip":"wave","rate":0.5,"paused":true,"seek":1.25})");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->avatar, "demo-0");
  EXPECT_EQ(*r->clip, "wave");
  EXPECT_EQ(*r->rate, 0.5);
  EXPECT_TRUE(*r->paused);
  EXPECT_EQ(*r->seek, 1.25);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":3,"clip":1})")->clip, "1");
  // root_motion (PROTOCOL.md §4, §6): one of three names, nothing else.
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","root_motion":"apply"})")->root_motion, posecast::anim::RootMotionMode::kApply);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","root_motion":"in_place"})")->root_motion, posecast::anim::RootMotionMode::kInPlace);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","root_motion":"off"})")->root_motion, posecast::anim::RootMotionMode::kOff);
  EXPECT_FALSE(parse_request(R"({"type":"set","avatar":"a"})")->root_motion);
  for (const char* bad : {R"("on")", "true", "1", R"("APPLY")", "null"})
    EXPECT_EQ(parse_request(std::string(R"({"type":"set","avatar":"a","root_motion":)") + bad + "}").error(), ProtoError::kBadField) << bad;
  ControlRequest rm;
  rm.type = RequestType::kSet;
  rm.avatar = "a";
  rm.root_motion = posecast::anim::RootMotionMode::kInPlace;
  EXPECT_EQ(parse_request(to_json_text(rm))->root_motion, posecast::anim::RootMotionMode::kInPlace);
  // lod (§4 Level of detail): 1, 2, 4 (2.0 is the integer 2) or "auto".
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","lod":4})")->lod, 4);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","lod":2.0})")->lod, 2);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","lod":"auto"})")->lod, kLodAuto);
  EXPECT_FALSE(parse_request(R"({"type":"set","avatar":"a"})")->lod);
  for (const char* bad : {"0", "3", "8", "-1", "1.5", "\"fast\"", "null", "true"})
    EXPECT_EQ(parse_request(std::string(R"({"type":"set","avatar":"a","lod":)") + bad + "}").error(), ProtoError::kBadField) << bad;
  EXPECT_EQ(parse_request(R"({"type":"list"})")->type, RequestType::kList);
  EXPECT_EQ(parse_request(R"({"type":"stats","id":-5})")->id, -5);
  EXPECT_EQ(parse_request(R"({"type":"unsubscribe","avatars":"*"})")->type, RequestType::kUnsubscribe);
  // Round trip through the client-side writer.
  ControlRequest req;
  req.type = RequestType::kSubscribe;
  req.avatars = {false, {"a", "b"}};
  req.encoding = Encoding::kTrsF32;
  req.rate_divisor = 2;
  auto back = parse_request(to_json_text(req));
  ASSERT_TRUE(back);
  EXPECT_FALSE(back->fill);
  req.rate_divisor = 1;
  req.fill = true;
  EXPECT_TRUE(parse_request(to_json_text(req))->fill);
  req.fill = false;
  req.rate_divisor = 2;
  back = parse_request(to_json_text(req));
  ASSERT_TRUE(back);
  EXPECT_EQ(back->avatars.names.size(), 2u);
  EXPECT_EQ(back->encoding, Encoding::kTrsF32);
  EXPECT_EQ(back->rate_divisor, 2u);
}

TEST(Control, StateNamesAvatarsLikeSubscribe) {
  auto r = parse_request(R"({"type":"state","avatars":["demo-0",1],"id":7})");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->type, RequestType::kState);
  EXPECT_EQ(r->avatars.names, (std::vector<std::string>{"demo-0", "1"}));
  EXPECT_TRUE(parse_request(R"({"type":"state"})")->avatars.all);  // default "*"
  EXPECT_FALSE(parse_request(R"({"type":"state","avatars":[]})"));
  EXPECT_FALSE(parse_request(R"({"type":"state","avatars":2.5})"));
  ControlRequest req;
  req.type = RequestType::kState;
  req.avatars = {false, {"a"}};
  auto back = parse_request(to_json_text(req));
  ASSERT_TRUE(back);
  EXPECT_EQ(back->type, RequestType::kState);
  EXPECT_EQ(back->avatars.names, std::vector<std::string>{"a"});
}

TEST(Control, SceneEditRequests) {
  auto add = parse_request(R"({"type":"add_avatar","id":7,"name":"guest","file":"people/guest.glb"})");
  ASSERT_TRUE(add);
  EXPECT_EQ(add->type, RequestType::kAddAvatar);
  EXPECT_EQ(add->name, "guest");
  EXPECT_EQ(*add->file, "people/guest.glb");
  EXPECT_FALSE(add->builtin);
  EXPECT_EQ(*parse_request(R"({"type":"add_avatar","name":"b","builtin":"demo"})")->builtin, "demo");
  EXPECT_FALSE(add->lod);
  EXPECT_FALSE(add->priority);
  const auto ranked = parse_request(R"({"type":"add_avatar","name":"b","builtin":"demo","lod":4,"priority":-1000000})");
  ASSERT_TRUE(ranked);
  EXPECT_EQ(*ranked->lod, 4);
  EXPECT_EQ(*ranked->priority, -1000000);
  const auto back_ranked = parse_request(to_json_text(*ranked));
  ASSERT_TRUE(back_ranked);
  EXPECT_EQ(*back_ranked->priority, -1000000);
  EXPECT_EQ(*back_ranked->lod, 4);
  EXPECT_EQ(parse_request(R"({"type":"remove_avatar","name":"guest"})")->type, RequestType::kRemoveAvatar);
  EXPECT_EQ(parse_request(R"({"type":"reload","name":"guest"})")->name, "guest");
  const std::string long_name(kMaxAvatarNameBytes + 1, 'n');
  const std::string long_path(kMaxAssetPathBytes + 1, 'p');
  for (const std::string& bad : {std::string(R"({"type":"add_avatar","name":"a"})"),                       // neither
                                std::string(R"({"type":"add_avatar","name":"a","file":"x","builtin":"demo"})"),  // both
                                std::string(R"({"type":"add_avatar","name":"a","builtin":"random"})"),
                                std::string(R"({"type":"add_avatar","name":"a","file":""})"),
                                std::string(R"({"type":"add_avatar","name":"a","file":7})"),
                                std::string(R"({"type":"add_avatar","name":"a","builtin":"demo","lod":3})"),
                                std::string(R"({"type":"add_avatar","name":"a","builtin":"demo","priority":1000001})"),
                                std::string(R"({"type":"add_avatar","name":"a","builtin":"demo","priority":0.5})"),
                                R"({"type":"add_avatar","name":"a","file":")" + long_path + R"("})",
                                std::string(R"({"type":"remove_avatar"})"),
                                std::string(R"({"type":"reload","name":""})"),
                                R"({"type":"reload","name":")" + long_name + R"("})"}) {
    RequestFailure f;
    EXPECT_EQ(parse_request(bad, &f).error(), ProtoError::kBadField) << bad;
    EXPECT_FALSE(f.why.empty());
  }
  auto back = parse_request(to_json_text(*add));
  ASSERT_TRUE(back);
  EXPECT_EQ(back->type, RequestType::kAddAvatar);
  EXPECT_EQ(back->name, "guest");
  EXPECT_EQ(*back->file, "people/guest.glb");
}

TEST(Control, SetLayersFadeAndRamp) {
  auto r = parse_request(R"({"type":"set","avatar":"demo-0","fade":0.5,"rate":2,"ramp":1.5,"layers":[
      {"clip":"walk","weight":1},{"clip":1,"weight":0.25,"mask":"upper_body","additive":true}]})");
  ASSERT_TRUE(r);
  EXPECT_FALSE(r->clip);
  ASSERT_TRUE(r->layers);
  ASSERT_EQ(r->layers->size(), 2u);
  EXPECT_EQ((*r->layers)[0].clip, "walk");
  EXPECT_EQ((*r->layers)[0].weight, 1.0);
  EXPECT_FALSE((*r->layers)[0].mask);
  EXPECT_FALSE((*r->layers)[0].additive);
  EXPECT_EQ((*r->layers)[1].clip, "1");
  EXPECT_EQ((*r->layers)[1].weight, 0.25);
  EXPECT_EQ(*(*r->layers)[1].mask, "upper_body");
  EXPECT_TRUE((*r->layers)[1].additive);
  EXPECT_EQ(*r->fade, 0.5);
  EXPECT_EQ(*r->ramp, 1.5);
  // An empty list is allowed: nothing plays, the avatar fades to its rest pose.
  EXPECT_TRUE(parse_request(R"({"type":"set","avatar":"a","layers":[],"fade":1})")->layers->empty());
  // A layer's weight defaults to 1; the writer round-trips every field.
  auto back = parse_request(to_json_text(*r));
  ASSERT_TRUE(back);
  ASSERT_EQ(back->layers->size(), 2u);
  EXPECT_EQ(*(*back->layers)[1].mask, "upper_body");
  EXPECT_TRUE((*back->layers)[1].additive);
  EXPECT_EQ((*back->layers)[1].weight, 0.25);
  EXPECT_EQ(*back->fade, 0.5);
  EXPECT_EQ(*back->ramp, 1.5);
  EXPECT_EQ(parse_request(R"({"type":"set","avatar":"a","layers":[{"clip":"x"}]})")->layers->front().weight, 1.0);
}

TEST(ControlValidation, WrongTypesAreErrorsWithReasons) {
  const struct { const char* text; ProtoError e; const char* why; } cases[] = {
      {"", ProtoError::kBadJson, "not a JSON object"},
      {"[1,2]", ProtoError::kBadJson, "not a JSON object"},
      {"{\"type\":", ProtoError::kBadJson, "not a JSON object"},
      {R"({"id":1})", ProtoError::kBadField, "\"type\""},
      {R"({"type":5})", ProtoError::kBadField, "\"type\""},
      {R"({"type":"dance"})", ProtoError::kBadField, "unknown request type"},
      {R"({"type":"list","id":"x"})", ProtoError::kBadField, "\"id\""},
      {R"({"type":"subscribe","avatars":[]})", ProtoError::kBadField, "\"avatars\""},
      {R"({"type":"subscribe","avatars":[{"a":1}]})", ProtoError::kBadField, "\"avatars\""},
      {R"({"type":"subscribe","encoding":"PNG"})", ProtoError::kBadField, "\"encoding\""},
      {R"({"type":"subscribe","space":3})", ProtoError::kBadField, "\"space\""},
      {R"({"type":"subscribe","encoding":"TRS_Q","space":"palette"})", ProtoError::kBadField, "local space only"},
      {R"({"type":"subscribe","rate_divisor":0})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","rate_divisor":2.5})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","rate_divisor":241.0})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","rate_divisor":-2.0})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","rate_divisor":0.0})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","rate_divisor":1e300})", ProtoError::kBadField, "rate_divisor"},
      {R"({"type":"subscribe","fill":1})", ProtoError::kBadField, "\"fill\" must be"},
      {R"({"type":"subscribe","fill":true,"udp":true})", ProtoError::kBadField, "not \"udp\""},
      {R"({"type":"subscribe","fill":true,"rate_divisor":2})", ProtoError::kBadField, "\"rate_divisor\" 1"},
      {R"({"type":"subscribe","avatars":[1.5]})", ProtoError::kBadField, "\"avatars\""},
      {R"({"type":"subscribe","avatars":-1})", ProtoError::kBadField, "\"avatars\""},
      {R"({"type":"subscribe","avatars":4294967296})", ProtoError::kBadField, "\"avatars\""},
      {R"({"type":"set","avatar":2.5})", ProtoError::kBadField, "\"avatar\""},
      {R"({"type":"set","avatar":"a","clip":65536})", ProtoError::kBadField, "\"clip\""},
      {R"({"type":"set","avatar":"a","clip":0.5})", ProtoError::kBadField, "\"clip\""},
      {R"({"type":"list","id":1.5})", ProtoError::kBadField, "\"id\""},
      {R"({"type":"list","id":9007199254740992})", ProtoError::kBadField, "\"id\""},
      {R"({"type":"list","id":18446744073709551615})", ProtoError::kBadField, "\"id\""},
      {R"({"type":"list","id":-9007199254740992.0})", ProtoError::kBadField, "\"id\""},
      {R"({"type":"set"})", ProtoError::kBadField, "\"avatar\" is required"},
      {R"({"type":"set","avatar":true})", ProtoError::kBadField, "\"avatar\""},
      {R"({"type":"set","avatar":"a","rate":"fast"})", ProtoError::kBadField, "\"rate\""},
      {R"({"type":"set","avatar":"a","rate":1e300})", ProtoError::kBadField, "\"rate\""},
      {R"({"type":"set","avatar":"a","paused":1})", ProtoError::kBadField, "\"paused\""},
      {R"({"type":"set","avatar":"a","clip":-1})", ProtoError::kBadField, "\"clip\""},
      // Layers, fades and ramps (issue 13).
      {R"({"type":"set","avatar":"a","clip":"walk","layers":[]})", ProtoError::kBadField, "exclude each other"},
      {R"({"type":"set","avatar":"a","layers":{}})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":0},{"clip":0},{"clip":0},{"clip":0},{"clip":0}]})",
       ProtoError::kBadField, "at most 4"},
      {R"({"type":"set","avatar":"a","layers":[{"weight":1}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":true}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":0,"weight":-0.5}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":0,"weight":1001}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":0,"mask":3}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[{"clip":0,"additive":"yes"}]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","layers":[7]})", ProtoError::kBadField, "\"layers\""},
      {R"({"type":"set","avatar":"a","clip":0,"fade":-1})", ProtoError::kBadField, "\"fade\""},
      {R"({"type":"set","avatar":"a","clip":0,"fade":61})", ProtoError::kBadField, "\"fade\""},
      {R"({"type":"set","avatar":"a","clip":0,"fade":"slow"})", ProtoError::kBadField, "\"fade\""},
      {R"({"type":"set","avatar":"a","fade":1})", ProtoError::kBadField, "needs \"clip\" or \"layers\""},
      {R"({"type":"set","avatar":"a","rate":2,"ramp":-1})", ProtoError::kBadField, "\"ramp\""},
      {R"({"type":"set","avatar":"a","ramp":1})", ProtoError::kBadField, "needs \"rate\""},
  };
  for (const auto& c : cases) {
    RequestFailure failure;
    auto r = parse_request(c.text, &failure);
    ASSERT_FALSE(r) << c.text;
    EXPECT_EQ(r.error(), c.e) << c.text;
    EXPECT_NE(failure.why.find(c.why), std::string::npos) << c.text << " -> " << failure.why;
  }
  EXPECT_EQ(parse_request(std::string(kMaxControlBytes + 1, ' ')).error(), ProtoError::kBadJson);
}

TEST(ControlValidation, RandomGarbageNeverThrows) {
  std::mt19937 rng(5);
  const std::string alphabet = "{}[]\":,.-0123456789eE truefalsnul\\\"typesubscribeavatars*";
  for (int i = 0; i < 20000; ++i) {
    std::string s(rng() % 64, ' ');
    for (char& c : s) c = alphabet[rng() % alphabet.size()];
    EXPECT_NO_THROW((void)parse_request(s));
    EXPECT_NO_THROW((void)parse_reply(s));
  }
}

// Issue 9, item 5: many JSON writers emit integers as 2.0; every integer field
// takes a number without fraction in its range (PROTOCOL.md §4), written either way.
TEST(Control, IntegralFloatsAreIntegers) {
  auto r = parse_request(R"({"type":"subscribe","id":7.0,"avatars":[1.0,"demo-2",3e0],"rate_divisor":2.0})");
  ASSERT_TRUE(r);
  EXPECT_EQ(*r->id, 7);
  EXPECT_EQ(r->avatars.names, (std::vector<std::string>{"1", "demo-2", "3"}));
  EXPECT_EQ(r->rate_divisor, 2u);
  EXPECT_EQ(parse_request(R"({"type":"subscribe","rate_divisor":240.0})")->rate_divisor, 240u);
  EXPECT_EQ(parse_request(R"({"type":"subscribe","rate_divisor":1E1})")->rate_divisor, 10u);
  EXPECT_EQ(parse_request(R"({"type":"subscribe","avatars":4.0})")->avatars.names, std::vector<std::string>{"4"});
  r = parse_request(R"({"type":"set","avatar":5.0,"clip":2.0})");
  ASSERT_TRUE(r);
  EXPECT_EQ(r->avatar, "5");
  EXPECT_EQ(*r->clip, "2");
  // id: the integers every JSON implementation holds exactly, |id| <= 2^53 - 1.
  EXPECT_EQ(parse_request(R"({"type":"list","id":9007199254740991})")->id, 9007199254740991);
  EXPECT_EQ(parse_request(R"({"type":"list","id":-9007199254740991.0})")->id, -9007199254740991);
  EXPECT_EQ(parse_request(R"({"type":"list","id":-0.0})")->id, 0);
  // Avatar ids are u32 and clip indices u16 on the wire (SKELETON, POSE).
  EXPECT_EQ(parse_request(R"({"type":"subscribe","avatars":4294967295})")->avatars.names,
            std::vector<std::string>{"4294967295"});
  EXPECT_EQ(*parse_request(R"({"type":"set","avatar":"a","clip":65535})")->clip, "65535");
}

namespace {

// Runs `f` on a thread with a 256 KiB stack (a server I/O thread has 2 MiB or
// less; sanitizers make frames bigger), so a parse whose stack use grows
// with the input's nesting crashes the test instead of passing by luck.
void run_on_small_stack(const std::function<void()>& f) {
  constexpr std::size_t kStackBytes = 256u << 10;
  pthread_attr_t attr;
  ASSERT_EQ(pthread_attr_init(&attr), 0);
  ASSERT_EQ(pthread_attr_setstacksize(&attr, kStackBytes), 0);
  pthread_t thread;
  auto body = [](void* arg) -> void* {
    (*static_cast<const std::function<void()>*>(arg))();
    return nullptr;
  };
  ASSERT_EQ(pthread_create(&thread, &attr, body, const_cast<std::function<void()>*>(&f)), 0);
  pthread_join(thread, nullptr);
  pthread_attr_destroy(&attr);
}

// `depth` levels of `open` ... `close` around `core`, e.g. {"a":{"a":1}}.
std::string nest(std::size_t depth, std::string_view open, std::string_view core, std::string_view close) {
  std::string s;
  for (std::size_t i = 0; i < depth; ++i) s += open;
  s += core;
  for (std::size_t i = 0; i < depth; ++i) s += close;
  return s;
}

}  // namespace

// Issue 9, item 9: one 64 KiB request of nested arrays or objects overflowed
// the server's stack (the parsed tree was copied recursively, once per level).
// Whatever the nesting, the answer is bad_json, on a small stack.
TEST(ControlValidation, DeepNestingIsBadJsonNotACrash) {
  const std::size_t arrays = (kMaxControlBytes - 8) / 2;  // {"a":[[...]]} filling 64 KiB
  const std::size_t objects = (kMaxControlBytes - 2) / 6;  // {"a":{"a":...1...}}
  const std::string inputs[] = {
      std::string(kMaxControlBytes, '['),  // unclosed
      "{\"a\":" + nest(arrays, "[", "", "]") + "}",
      nest(objects, "{\"a\":", "1", "}"),
      R"({"type":"list","id":1,"x":)" + nest(arrays - 16, "[", "", "]") + "}",
  };
  for (const std::string& text : inputs) {
    ASSERT_LE(text.size(), kMaxControlBytes);
    run_on_small_stack([&] {
      RequestFailure failure;
      const auto r = parse_request(text, &failure);
      ASSERT_FALSE(r);
      EXPECT_EQ(r.error(), ProtoError::kBadJson);
      EXPECT_NE(failure.why.find("nest"), std::string::npos) << failure.why;
      const auto reply = parse_reply(text);  // the client's side reads the same way
      ASSERT_FALSE(reply);
      EXPECT_EQ(reply.error(), ProtoError::kBadJson);
    });
  }
}

// The limit counts objects and arrays, the top-level object being depth 1;
// brackets inside strings (also after an escaped quote) do not count.
TEST(ControlValidation, NestingLimitIsExact) {
  // kMaxJsonDepth levels in all: the top object plus kMaxJsonDepth - 1 arrays.
  const std::string at_limit = R"({"type":"list","x":)" + nest(kMaxJsonDepth - 1, "[", "", "]") + "}";
  const std::string past_limit = R"({"type":"list","x":)" + nest(kMaxJsonDepth, "[", "", "]") + "}";
  EXPECT_TRUE(parse_request(at_limit));
  EXPECT_TRUE(parse_reply(at_limit));
  EXPECT_EQ(parse_request(past_limit).error(), ProtoError::kBadJson);
  EXPECT_EQ(parse_reply(past_limit).error(), ProtoError::kBadJson);
  const std::string brackets_in_string = R"({"type":"list","x":"\")" + std::string(1000, '[') + R"("})";
  EXPECT_TRUE(parse_request(brackets_in_string));
}

TEST(Control, RepliesAndFraming) {
  const auto e = make_error(9, "unknown_avatar", "no avatar \"x\"");
  auto parsed = parse_reply(e.dump());
  ASSERT_TRUE(parsed);
  EXPECT_EQ((*parsed)["code"], "unknown_avatar");
  EXPECT_EQ((*parsed)["id"], 9);
  EXPECT_FALSE(parse_reply(R"({"code":1})"));
  std::vector<std::byte> buf(64);
  auto n = encode_control(R"({"type":"list"})", buf);
  ASSERT_TRUE(n);
  auto split = split_message(std::span(buf).first(*n));
  ASSERT_TRUE(split);
  EXPECT_EQ(split->header.type, MessageType::kControl);
  EXPECT_EQ(control_text(split->body), R"({"type":"list"})");
}

// Defect: errors about a field did not echo the request's id, every other reply did.
TEST(ControlParse, AFailureKeepsTheRequestIdForTheErrorReply) {
  RequestFailure failure;
  ASSERT_FALSE(parse_request(R"({"type":"subscribe","id":42,"encoding":"MP3"})", &failure));
  EXPECT_EQ(failure.id, 42);
  failure = {};
  ASSERT_FALSE(parse_request(R"({"type":"dance","id":7})", &failure));
  EXPECT_EQ(failure.id, 7);
  failure = {};
  ASSERT_FALSE(parse_request(R"({"type":"list","id":"seven"})", &failure));
  EXPECT_FALSE(failure.id) << "an id that is not an integer cannot be echoed";
}
