// Framing, HELLO / WELCOME and SKELETON: round trips and *_validation cases.
#include <algorithm>
#include <cstring>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/rig_document.h"
#include "proto/byte_io.h"
#include "proto/describe.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "proto/skeleton_message.h"

using namespace posecast;
using namespace posecast::proto;

namespace {

template <typename M>
std::vector<std::byte> encoded(const M& m) {
  std::vector<std::byte> buf(measure(m));
  auto n = encode(m, buf);
  EXPECT_TRUE(n);
  EXPECT_EQ(n.value_or(0), buf.size());
  return buf;
}

SkeletonMessage demo_skeleton() {
  const auto asset = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  return describe_avatar(asset.skins[0], asset.clip_names, 3, "demo-3", "demo.glb");
}

}  // namespace

TEST(FramingValidation, HeaderChecks) {
  std::vector<std::byte> b(8);
  ByteWriter w(b);
  write_header(w, MessageType::kPose, 100);
  EXPECT_EQ(read_header(b)->body_length, 100u);
  EXPECT_EQ(read_header(std::span(b).first(7)).error(), ProtoError::kTruncated);
  EXPECT_EQ(read_header(b, 99).error(), ProtoError::kTooLarge);  // caller's smaller limit
  b[4] = std::byte{0x63};
  EXPECT_EQ(read_header(b).error(), ProtoError::kUnknownType);
  b[4] = std::byte{5};
  b[6] = std::byte{1};
  EXPECT_EQ(read_header(b).error(), ProtoError::kBadReserved);
  b[6] = std::byte{0};
  b[3] = std::byte{0x7F};  // ~2 GB body: rejected before anyone allocates
  EXPECT_EQ(read_header(b).error(), ProtoError::kTooLarge);
}

TEST(Handshake, RoundTripAndNegotiation) {
  const Hello h{1, 3, "client"};
  auto msg = encoded(h);
  auto split = split_message(msg);
  ASSERT_TRUE(split);
  EXPECT_EQ(split->header.type, MessageType::kHello);
  Hello back;
  ASSERT_TRUE(decode(split->body, back));
  EXPECT_EQ(back.client_name, "client");
  EXPECT_EQ(*negotiate_version(back), kProtocolVersion);
  EXPECT_EQ(negotiate_version(Hello{2, 5, ""}).error(), ProtoError::kUnsupportedVersion);

  const Welcome w{1, 60, 0xABCDEF, 123456789, 42, "srv"};
  msg = encoded(w);
  Welcome wb;
  ASSERT_TRUE(decode(split_message(msg)->body, wb));
  EXPECT_EQ(wb.tick_hz, 60);
  EXPECT_EQ(wb.server_id, 0xABCDEFu);
  EXPECT_EQ(wb.tick, 42u);
  EXPECT_EQ(wb.server_name, "srv");
}

TEST(HandshakeValidation, TruncationMagicVersionTrailing) {
  const auto msg = encoded(Hello{1, 1, "abc"});
  const auto body = split_message(msg)->body;
  Hello h;
  for (std::size_t n = 0; n < body.size(); ++n) EXPECT_FALSE(decode(body.first(n), h)) << n;
  std::vector<std::byte> bad(body.begin(), body.end());
  bad[0] = std::byte{'X'};
  EXPECT_EQ(decode(bad, h).error(), ProtoError::kBadMagic);
  bad = {body.begin(), body.end()};
  bad.push_back(std::byte{1});
  EXPECT_EQ(decode(bad, h).error(), ProtoError::kTrailingBytes);
  bad = {body.begin(), body.end()};
  bad[4] = std::byte{9};  // version_min 9 > version_max 1
  EXPECT_EQ(decode(bad, h).error(), ProtoError::kOutOfRange);
  EXPECT_EQ(encode(Hello{1, 1, std::string(300, 'x')}, bad).error(), ProtoError::kBadString);

  const auto wmsg = encoded(Welcome{});
  const auto wbody = split_message(wmsg)->body;
  Welcome w;
  for (std::size_t n = 0; n < wbody.size(); ++n) EXPECT_FALSE(decode(wbody.first(n), w)) << n;
  std::vector<std::byte> wbad(wbody.begin(), wbody.end());
  wbad[4] = std::byte{2};
  EXPECT_EQ(decode(wbad, w).error(), ProtoError::kUnsupportedVersion);
}

TEST(SkeletonMessage, RoundTripDemoAvatar) {
  const SkeletonMessage m = demo_skeleton();
  EXPECT_EQ(m.nodes.size(), 23u);
  EXPECT_EQ(m.joints.size(), 22u);
  EXPECT_EQ(m.nodes[0].joint, -1);  // the helper root
  const auto msg = encoded(m);
  SkeletonMessage back;
  ASSERT_TRUE(decode(split_message(msg)->body, back));
  EXPECT_EQ(back.avatar_name, "demo-3");
  EXPECT_EQ(back.source, "demo.glb");
  ASSERT_EQ(back.nodes.size(), m.nodes.size());
  for (std::size_t i = 0; i < m.nodes.size(); ++i) {
    EXPECT_EQ(back.nodes[i].name, m.nodes[i].name);
    EXPECT_EQ(back.nodes[i].parent, m.nodes[i].parent);
    EXPECT_EQ(back.nodes[i].rest.translation.y, m.nodes[i].rest.translation.y);
  }
  for (std::size_t j = 0; j < m.joints.size(); ++j)
    for (int k = 0; k < 12; ++k) EXPECT_EQ(back.joints[j].inverse_bind.m[k], m.joints[j].inverse_bind.m[k]);
  ASSERT_EQ(back.clips.size(), 3u);  // walk, wave, walk_forward
  EXPECT_EQ(back.clips[1].name, "wave");
  EXPECT_EQ(back.clips[1].duration, 2.0f);
  EXPECT_EQ(back.clips[2].name, "walk_forward");
  EXPECT_EQ(back.quantization.rotation_bits, 15);
  // Bounds cover the rest pose and the walk's hip bob (0.91..0.95 m).
  EXPECT_LE(back.quantization.translation_min.y, -0.42f);
  EXPECT_GE(back.quantization.translation_max.y, 0.95f);
}

TEST(SkeletonMessageValidation, EveryPrefixAndBadFields) {
  const auto msg = encoded(demo_skeleton());
  const auto body = split_message(msg)->body;
  SkeletonMessage m;
  for (std::size_t n = 0; n < body.size(); n += 1) EXPECT_FALSE(decode(body.first(n), m)) << n;
  auto with = [&](std::size_t offset, std::vector<uint8_t> bytes) {
    std::vector<std::byte> b(body.begin(), body.end());
    for (std::size_t i = 0; i < bytes.size(); ++i) b[offset + i] = std::byte(bytes[i]);
    SkeletonMessage out;
    return decode(b, out);
  };
  // Offsets: avatar_id(4) + "demo-3"(1+6) + "demo.glb"(1+8) + "demo_humanoid"(1+13) = 34 -> node_count.
  const std::size_t node_count_at = 34, first_node = 36;
  EXPECT_EQ(with(node_count_at, {0, 0}).error(), ProtoError::kBadCount);
  EXPECT_EQ(with(node_count_at, {0xFF, 0xFF}).error(), ProtoError::kBadCount);  // above kMaxWireNodes
  EXPECT_EQ(with(node_count_at, {0xFF, 0x03}).error(), ProtoError::kTruncated);  // 1023: more than the bytes hold
  EXPECT_EQ(with(first_node, {0, 0}).error(), ProtoError::kOutOfRange);          // root's parent 0 = itself
  EXPECT_EQ(with(first_node, {0xFE, 0xFF}).error(), ProtoError::kOutOfRange);    // parent -2
  // Node 0 rest translation x (after parent 2, gltf 4, joint 2, name "Avatar" 1+6) = NaN.
  EXPECT_EQ(with(first_node + 15, {0, 0, 0xC0, 0x7F}).error(), ProtoError::kNonFinite);
  std::vector<std::byte> longer(body.begin(), body.end());
  longer.push_back(std::byte{0});
  EXPECT_EQ(decode(longer, m).error(), ProtoError::kTrailingBytes);
  SkeletonMessage too_long = demo_skeleton();
  too_long.nodes[2].name = std::string(256, 'n');
  std::vector<std::byte> buf(measure(too_long));
  EXPECT_EQ(encode(too_long, buf).error(), ProtoError::kBadString);
}

namespace {

// Well-formed and ill-formed UTF-8 by hand, from the Unicode Standard's
// table 3-7 (well-formed byte sequences) and its boundary cases.
const std::string kValidUtf8[] = {
    "", "abc", "\xc3\xa9" /* é */, "\xe2\x82\xac" /* € */, "\xf0\x9f\x98\x80" /* U+1F600 */,
    "\xc2\x80" /* U+0080, first 2-byte */, "\xed\x9f\xbf" /* U+D7FF, below the surrogates */,
    "\xee\x80\x80" /* U+E000, above them */, "\xef\xbf\xbf" /* U+FFFF */, "\xf4\x8f\xbf\xbf" /* U+10FFFF, last */,
};
const std::string kInvalidUtf8[] = {
    "\x80", "\xbf" /* lone continuation bytes */, "\xc0\x80", "\xc1\xbf" /* overlong 2-byte */,
    "\xe0\x80\x80", "\xe0\x9f\xbf" /* overlong 3-byte (U+07FF) */, "\xf0\x80\x80\x80",
    "\xf0\x8f\xbf\xbf" /* overlong 4-byte (U+FFFF) */, "\xed\xa0\x80", "\xed\xbf\xbf" /* surrogates D800, DFFF */,
    "\xf4\x90\x80\x80" /* U+110000 */, "\xf5\x80\x80\x80", "\xfe", "\xff", "\xc3" /* truncated */,
    "\xe2\x82", "\xf0\x9f\x98", "\xc3\x41" /* lead byte, then ASCII */, "ok\xe9", /* Latin-1 é */
};

// `bytes` with every occurrence of `from` replaced by `to` (same length).
std::vector<std::byte> patched(std::span<const std::byte> bytes, std::string_view from, std::string_view to) {
  std::vector<std::byte> out(bytes.begin(), bytes.end());
  EXPECT_EQ(from.size(), to.size());
  const auto f = std::as_bytes(std::span(from.data(), from.size()));
  std::size_t hits = 0;
  for (auto it = out.begin(); (it = std::search(it, out.end(), f.begin(), f.end())) != out.end(); it += f.size(), ++hits)
    std::memcpy(&*it, to.data(), to.size());
  EXPECT_GT(hits, 0u) << from;
  return out;
}

}  // namespace

TEST(StringValidation, Utf8WellFormedByTable) {
  for (const std::string& s : kValidUtf8) EXPECT_TRUE(is_utf8(s)) << testing::PrintToString(s);
  for (const std::string& s : kInvalidUtf8) EXPECT_FALSE(is_utf8(s)) << testing::PrintToString(s);
}

// Issue 9, item 5: a non-UTF-8 client_name was accepted. Every str8 a decoder
// reads is UTF-8 or the message is bad_string; the encoders refuse to write one.
TEST(StringValidation, DecodersRejectNonUtf8Strings) {
  for (const std::string& bad : kInvalidUtf8) {
    const std::string marker(bad.size(), '~');  // same length, patched to `bad` in the encoded bytes
    const auto hello = encoded(Hello{1, 1, "n" + marker});
    Hello h;
    EXPECT_EQ(decode(patched(split_message(hello)->body, marker, bad), h).error(), ProtoError::kBadString);
    std::vector<std::byte> buf(1024);
    EXPECT_EQ(encode(Hello{1, 1, bad}, buf).error(), ProtoError::kBadString);

    Welcome welcome;
    welcome.server_name = marker;
    const auto wmsg = encoded(welcome);
    Welcome w;
    EXPECT_EQ(decode(patched(split_message(wmsg)->body, marker, bad), w).error(), ProtoError::kBadString);
    welcome.server_name = bad;
    EXPECT_EQ(encode(welcome, buf).error(), ProtoError::kBadString);

    // Each string field of SKELETON in turn.
    for (int field = 0; field < 5; ++field) {
      SkeletonMessage m = demo_skeleton();
      std::string* s[] = {&m.avatar_name, &m.source, &m.skin_name, &m.nodes[4].name, &m.clips[1].name};
      *s[field] = marker;
      const auto smsg = encoded(m);
      SkeletonMessage back;
      EXPECT_EQ(decode(patched(split_message(smsg)->body, marker, bad), back).error(), ProtoError::kBadString)
          << field << " " << testing::PrintToString(bad);
      *s[field] = bad;
      std::vector<std::byte> big(measure(m));
      EXPECT_EQ(encode(m, big).error(), ProtoError::kBadString);
    }
  }
  for (const std::string& good : kValidUtf8) {
    Hello h;
    EXPECT_TRUE(decode(split_message(encoded(Hello{1, 1, good}))->body, h)) << testing::PrintToString(good);
    EXPECT_EQ(h.client_name, good);
  }
}

// Names the server takes from files and options are made UTF-8 before they
// go on the wire: an ill-formed byte becomes U+FFFD, and a name over 255 bytes
// is cut at a character boundary, never inside one.
TEST(StringValidation, DescribeMakesNamesUtf8) {
  const auto asset = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
  const std::string euro = "\xe2\x82\xac";
  std::string long_name = "a", expected = "a";
  for (int i = 0; i < 200; ++i) long_name += euro;  // 601 bytes
  for (int i = 0; i < 84; ++i) expected += euro;    // 253 bytes: an 85th euro would end at byte 256
  const SkeletonMessage m = describe_avatar(asset.skins[0], asset.clip_names, 1, long_name, "caf\xe9.glb");
  EXPECT_EQ(m.source, "caf\xef\xbf\xbd.glb");
  EXPECT_EQ(m.avatar_name, expected);
  SkeletonMessage back;
  EXPECT_TRUE(decode(split_message(encoded(m))->body, back));
}
