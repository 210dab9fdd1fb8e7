// PROTOCOL.md stays true to the code: each `<!-- example: NAME -->` hex dump in
// the document equals what the encoders write today, and decodes to the
// documented values. POSECAST_PRINT_EXAMPLES=1 prints the blocks to paste.
#include <cstdlib>
#include <fstream>
#include <iterator>
#include <map>
#include <sstream>

#include <gtest/gtest.h>

#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "proto/udp_datagram.h"
#include "tests/proto/protocol_examples.h"

using namespace posecast;
using namespace posecast::proto;

namespace {

std::map<std::string, std::vector<std::byte>> examples_in_document() {
  std::ifstream in(std::string(POSECAST_SOURCE_DIR) + "/proto/PROTOCOL.md");
  std::map<std::string, std::vector<std::byte>> out;
  std::string line, current;
  bool in_block = false;
  while (std::getline(in, line)) {
    if (line.rfind("<!-- example: ", 0) == 0) {
      current = line.substr(14, line.find(" -->") - 14);
      continue;
    }
    if (!current.empty() && line == "```hex") { in_block = true; continue; }
    if (in_block && line == "```") { in_block = false; current.clear(); continue; }
    if (in_block) {
      std::istringstream ls(line.substr(line.find(':') + 1));
      std::string byte;
      while (ls >> byte) out[current].push_back(std::byte(std::stoul(byte, nullptr, 16)));
    }
  }
  return out;
}

}  // namespace

TEST(ProtocolDocument, HexExamplesMatchTheEncoders) {
  const auto examples = test::protocol_examples();
  if (std::getenv("POSECAST_PRINT_EXAMPLES")) {
    for (const auto& e : examples) std::cout << "<!-- example: " << e.name << " -->\n```hex\n" << test::to_hex_block(e.bytes) << "```\n\n";
  }
  const auto doc = examples_in_document();
  for (const auto& e : examples) {
    ASSERT_TRUE(doc.count(e.name)) << "PROTOCOL.md has no example " << e.name;
    EXPECT_EQ(doc.at(e.name), e.bytes) << e.name << " differs; the code writes:\n" << test::to_hex_block(e.bytes);
  }
}

TEST(ProtocolDocument, HexExamplesDecodeToDocumentedValues) {
  auto doc = examples_in_document();
  auto body = [&](const char* name, MessageType type) {
    auto s = split_message(doc[name]);
    EXPECT_TRUE(s) << name;
    EXPECT_EQ(s->header.type, type) << name;
    return s->body;
  };
  Hello hello;
  ASSERT_TRUE(decode(body("hello", MessageType::kHello), hello));
  EXPECT_EQ(hello.client_name, "cli");
  Welcome welcome;
  ASSERT_TRUE(decode(body("welcome", MessageType::kWelcome), welcome));
  EXPECT_EQ(welcome.tick_hz, 30);
  EXPECT_EQ(welcome.server_time_us, 1000000u);
  auto sub = parse_request(control_text(body("control_subscribe", MessageType::kControl)));
  ASSERT_TRUE(sub);
  EXPECT_EQ(sub->encoding, Encoding::kTrsQ);
  SkeletonMessage sk;
  ASSERT_TRUE(decode(body("skeleton", MessageType::kSkeleton), sk));
  EXPECT_EQ(sk.nodes.size(), 3u);
  EXPECT_EQ(sk.nodes[2].name, "knee");
  const PoseLayout layout = PoseLayout::from(sk);
  std::vector<anim::Transform> locals(3);
  std::vector<anim::Mat34> mats(3);
  for (const char* name : {"pose_mat43_palette", "pose_trs_f32", "pose_trs_q"}) {
    auto h = decode_pose(layout, body(name, MessageType::kPose), {locals, mats});
    ASSERT_TRUE(h) << name << ": " << to_string(h.error());
    EXPECT_EQ(h->sequence, 41u);
    EXPECT_EQ(h->tick, 1234u);
    EXPECT_EQ(h->sample_time, 0.5f);
  }
  // The TRS_Q example: hip at 90 degrees about Z and (0, 0.5, 0); knee at rest.
  EXPECT_NEAR(locals[1].rotation.z, std::sqrt(0.5f), 1e-4f);
  EXPECT_NEAR(locals[1].translation.y, 0.5f, 2e-5f);
  EXPECT_EQ(locals[2].translation.y, -0.5f);
}

// §12's datagrams decode to the values its prose names: the keyframe is the
// §9 pose, the delta changes only the hip's w field (32767 -> 32691), the ack
// holds 42 and 41.
TEST(ProtocolDocument, UdpExamplesDecodeToDocumentedValues) {
  auto doc = examples_in_document();
  const PoseLayout layout = PoseLayout::from(test::example_skeleton());
  std::vector<QuantizedNode> key(3), next(3);
  auto k = decode_pose_datagram(layout, doc["udp_pose_keyframe"], {}, key);
  ASSERT_TRUE(k);
  EXPECT_EQ(k->token, 0x0102030405060708ull);
  EXPECT_EQ(k->sequence, 41u);
  EXPECT_EQ(key, test::example_quantized(test::example_locals()));
  EXPECT_EQ(k->flags, 0);
  // The blended keyframe differs from the keyframe in byte 7 alone: flags 01.
  ASSERT_EQ(doc["udp_pose_blended"].size(), doc["udp_pose_keyframe"].size());
  for (std::size_t i = 0; i < doc["udp_pose_blended"].size(); ++i)
    EXPECT_EQ(doc["udp_pose_blended"][i], i == 7 ? std::byte{0x01} : doc["udp_pose_keyframe"][i]) << i;
  std::vector<QuantizedNode> blended_nodes(3);
  auto b = decode_pose_datagram(layout, doc["udp_pose_blended"], {}, blended_nodes);
  ASSERT_TRUE(b);
  EXPECT_EQ(b->flags, kPoseFlagBlended);
  EXPECT_EQ(blended_nodes, key);
  auto d = decode_pose_datagram(layout, doc["udp_pose_delta"], key, next);
  ASSERT_TRUE(d);
  EXPECT_EQ(d->baseline_sequence(), 41u);
  EXPECT_EQ(d->sample_time, 0.53125f);
  EXPECT_EQ(d->flags, 0);
  EXPECT_EQ(key[1].largest(), 2u);
  EXPECT_EQ(key[1].rotation[2], 32767u);  // w: the third of x, y, w
  EXPECT_EQ(next[1].rotation[2], 32691u);
  EXPECT_EQ(next[0], key[0]);
  EXPECT_EQ(next[2], key[2]);
  const anim::Transform hip = dequantize_node(layout.quantization, next[1], layout.rest_translations[1]);
  EXPECT_NEAR(hip.rotation.w, std::cos(0.79f), 1e-4f);
  EXPECT_NEAR(hip.rotation.z, std::sin(0.79f), 1e-4f);
  AckDatagram ack;
  ASSERT_TRUE(decode(doc["udp_ack"], ack));
  EXPECT_EQ(ack.packet_sequence, 7u);
  ASSERT_EQ(ack.count, 1);
  EXPECT_EQ(ack.entries[0], (AckEntry{1, 42, 1}));
}

// Issue 9, item 5: the MAT43 palette example's prose named the translation
// (0, 1, 0) where its bytes hold (1, 0.5, 0). By hand: the hip's world
// T(0, 0.5, 0) * Rz(90 deg) times its inverse bind T(0, -1, 0) moves the origin
// to (0, 0.5, 0) + Rz(90 deg) (0, -1, 0) = (1, 0.5, 0).
TEST(ProtocolDocument, PaletteExampleProseMatchesItsBytes) {
  std::ifstream in(std::string(POSECAST_SOURCE_DIR) + "/proto/PROTOCOL.md");
  const std::string text((std::istreambuf_iterator<char>(in)), std::istreambuf_iterator<char>());
  const std::size_t para = text.find("POSE, MAT43_F32, palette space");
  ASSERT_NE(para, std::string::npos);
  const std::size_t open = text.find("translation (", para);
  ASSERT_NE(open, std::string::npos);
  std::string triple;  // "(x, y, z)" with "about" signs dropped and minus signs as '-'
  for (std::size_t i = open + 13; i < text.size() && text[i] != ')';) {
    if (text.compare(i, 3, "\u2248") == 0) i += 3;
    else if (text.compare(i, 3, "\u2212") == 0) triple += '-', i += 3;
    else triple += text[i++];
  }
  std::istringstream values(triple);
  float prose[3];
  char comma;
  ASSERT_TRUE(values >> prose[0] >> comma >> prose[1] >> comma >> prose[2]) << triple;
  const float by_hand[3] = {1.0f, 0.5f, 0.0f};
  auto doc = examples_in_document();
  SkeletonMessage sk;
  ASSERT_TRUE(decode(split_message(doc["skeleton"])->body, sk));
  std::vector<anim::Transform> locals(3);
  std::vector<anim::Mat34> mats(3);
  ASSERT_TRUE(decode_pose(PoseLayout::from(sk), split_message(doc["pose_mat43_palette"])->body, {locals, mats}));
  for (int r = 0; r < 3; ++r) {
    EXPECT_EQ(prose[r], by_hand[r]) << "PROTOCOL.md says translation (" << triple << ")";
    EXPECT_NEAR(mats[0](r, 3), by_hand[r], 1e-6f);  // the bytes agree with the maths
  }
}

// The root-moved examples (§6, §9, §12): the world block decodes to the
// documented (1.5, 0, -2) and yaw pi/2, and the pose is the TRS_Q example's.
TEST(ProtocolDocument, RootMovedExamplesDecodeToDocumentedValues) {
  auto doc = examples_in_document();
  const PoseLayout layout = PoseLayout::from(test::example_skeleton());
  auto split = split_message(doc["pose_root_moved"]);
  ASSERT_TRUE(split);
  std::vector<anim::Transform> locals(3), plain(3);
  const auto h = decode_pose(layout, split->body, {locals, {}});
  ASSERT_TRUE(h) << to_string(h.error());
  EXPECT_EQ(h->flags, kPoseFlagRootMoved);
  EXPECT_EQ(h->world.translation.x, 1.5f);
  EXPECT_EQ(h->world.translation.y, 0.0f);
  EXPECT_EQ(h->world.translation.z, -2.0f);
  EXPECT_NEAR(h->world.yaw, 3.14159265358979 / 2, 1e-7);
  auto plain_split = split_message(doc["pose_trs_q"]);
  ASSERT_TRUE(plain_split);
  ASSERT_TRUE(decode_pose(layout, plain_split->body, {plain, {}}));
  for (std::size_t i = 0; i < 3; ++i) EXPECT_EQ(locals[i].rotation.z, plain[i].rotation.z);
  std::vector<QuantizedNode> nodes(3);
  const auto u = decode_pose_datagram(layout, doc["udp_pose_root_moved"], {}, nodes);
  ASSERT_TRUE(u) << to_string(u.error());
  EXPECT_EQ(u->world, h->world);
  EXPECT_EQ(nodes, test::example_quantized(test::example_locals()));
}
