#include "tests/proto/protocol_examples.h"

#include <cmath>

#include <fmt/format.h>

#include "anim/local_to_model.h"
#include "anim/skeleton.h"
#include "proto/control.h"
#include "proto/handshake.h"
#include "proto/udp_datagram.h"

namespace posecast::test {

using namespace posecast::proto;

WorldTransform example_world() { return {{1.5f, 0, -2}, 1.57079633f}; }

SkeletonMessage example_skeleton() {
  SkeletonMessage m;
  m.avatar_id = 1;
  m.avatar_name = "demo-1";
  m.source = "demo.glb";
  m.skin_name = "leg";
  anim::Transform root, hip, knee;
  hip.translation = {0, 1, 0};
  knee.translation = {0, -0.5f, 0};
  m.nodes = {{-1, 0, -1, "root", root}, {0, 1, 0, "hip", hip}, {1, 2, 1, "knee", knee}};
  m.joints = {{1, anim::matrix_from_transform({{0, -1, 0}, {}, {1, 1, 1}})},
              {2, anim::matrix_from_transform({{0, -0.5f, 0}, {}, {1, 1, 1}})}};
  m.clips = {{0, "walk", 1.0f}};
  m.quantization.rotation_bits = 15;
  m.quantization.translation_bits = 16;
  m.quantization.translation_min = {-1, -1, -1};
  m.quantization.translation_max = {1, 1, 1};
  return m;
}

std::vector<anim::Transform> example_locals() {
  const SkeletonMessage m = example_skeleton();
  std::vector<anim::Transform> l;
  for (const auto& n : m.nodes) l.push_back(n.rest);
  const float s = std::sqrt(0.5f);
  l[1].rotation = {0, 0, s, s};
  l[1].translation = {0, 0.5f, 0};  // moved: TRS_Q sends it; knee stays at rest: TRS_Q omits it
  return l;
}

std::vector<anim::Transform> example_next_locals() {
  std::vector<anim::Transform> l = example_locals();
  l[1].rotation = anim::quat_from_axis_angle({0, 0, 1}, 1.58f);  // 90.5 degrees: the hip turns on
  return l;
}

std::vector<QuantizedNode> example_quantized(const std::vector<anim::Transform>& locals) {
  const PoseLayout layout = PoseLayout::from(example_skeleton());
  const FixedScales f(layout.quantization);
  std::vector<QuantizedNode> out;
  for (std::size_t i = 0; i < locals.size(); ++i)
    out.push_back(quantize_node(layout.quantization, f, locals[i], layout.rest_translations[i]));
  return out;
}

namespace {

template <typename F>
std::vector<std::byte> bytes_of(std::size_t capacity, F encode) {
  std::vector<std::byte> b(capacity);
  b.resize(*encode(std::span<std::byte>(b)));
  return b;
}

}  // namespace

std::vector<ProtocolExample> protocol_examples() {
  std::vector<ProtocolExample> out;
  out.push_back({"hello", bytes_of(64, [](auto b) { return encode(Hello{1, 1, "cli"}, b); })});
  out.push_back({"welcome", bytes_of(64, [](auto b) { return encode(Welcome{1, 30, 0x1122334455667788ull, 1000000, 30, "srv"}, b); })});
  out.push_back({"control_subscribe", bytes_of(256, [](auto b) {
                   return encode_control(R"({"type":"subscribe","id":1,"avatars":"*","encoding":"TRS_Q"})", b);
                 })});
  const SkeletonMessage sk = example_skeleton();
  out.push_back({"skeleton", bytes_of(1024, [&](auto b) { return encode(sk, b); })});
  const PoseLayout layout = PoseLayout::from(sk);
  const std::vector<anim::Transform> locals = example_locals();
  std::vector<anim::Mat34> models(3), palette(2);
  anim::Skeleton s;
  for (const auto& n : sk.nodes) s.parents.push_back(n.parent);
  anim::LocalToModelJob{.parents = s.parents, .locals = locals, .models = models}.Run();
  for (int j = 0; j < 2; ++j) palette[j] = anim::multiply(models[sk.joints[j].node], sk.joints[j].inverse_bind);
  const PoseHeader base{.avatar_id = 1, .sequence = 41, .tick = 1234, .clip = 0, .sample_time = 0.5f};
  PoseHeader h = base;
  h.encoding = Encoding::kMat43F32;
  h.space = Space::kPalette;
  out.push_back({"pose_mat43_palette", bytes_of(1024, [&](auto b) { return encode_pose(layout, h, {locals, palette}, b); })});
  h.encoding = Encoding::kTrsF32;
  h.space = Space::kLocal;
  out.push_back({"pose_trs_f32", bytes_of(1024, [&](auto b) { return encode_pose(layout, h, {locals, {}}, b); })});
  h.encoding = Encoding::kTrsQ;
  out.push_back({"pose_trs_q", bytes_of(1024, [&](auto b) { return encode_pose(layout, h, {locals, {}}, b); })});
  // Root moved (§6): the same TRS_Q pose, standing at (1.5, 0, -2) turned a quarter to the left.
  PoseHeader moved = h;
  moved.flags = kPoseFlagRootMoved;
  moved.world = example_world();
  out.push_back({"pose_root_moved", bytes_of(1024, [&](auto b) { return encode_pose(layout, moved, {locals, {}}, b); })});
  // UDP (PROTOCOL.md §12): the same pose as a keyframe, then the next frame
  // as a delta against it, then the client's ack of both.
  const std::vector<QuantizedNode> key = example_quantized(example_locals()), next = example_quantized(example_next_locals());
  const PoseDatagramHeader udp{.token = 0x0102030405060708ull, .avatar_id = 1, .sequence = 41, .tick = 1234, .clip = 0,
                               .encoding = Encoding::kTrsQ, .sample_time = 0.5f, .node_count = 3, .range_first = 0,
                               .range_count = 3};
  out.push_back({"udp_pose_keyframe", bytes_of(kMaxDatagramBytes, [&](auto b) { return encode_pose_datagram(layout, udp, key, {}, b); })});
  PoseDatagramHeader blended = udp;
  blended.flags = kPoseFlagBlended;
  out.push_back({"udp_pose_blended", bytes_of(kMaxDatagramBytes, [&](auto b) { return encode_pose_datagram(layout, blended, key, {}, b); })});
  PoseDatagramHeader udp_moved = udp;
  udp_moved.flags = kPoseFlagRootMoved;
  udp_moved.world = example_world();
  out.push_back({"udp_pose_root_moved", bytes_of(kMaxDatagramBytes, [&](auto b) { return encode_pose_datagram(layout, udp_moved, key, {}, b); })});
  PoseDatagramHeader delta = udp;
  delta.sequence = 42;
  delta.tick = 1235;
  delta.encoding = Encoding::kDelta;
  delta.baseline_age = 1;
  delta.sample_time = 0.53125f;
  out.push_back({"udp_pose_delta", bytes_of(kMaxDatagramBytes, [&](auto b) { return encode_pose_datagram(layout, delta, next, key, b); })});
  AckDatagram ack{.token = 0x0102030405060708ull, .packet_sequence = 7, .count = 1};
  ack.entries[0] = {1, 42, 0b1};  // holds 42 and 41
  out.push_back({"udp_ack", bytes_of(kMaxDatagramBytes, [&](auto b) { return encode(ack, b); })});
  return out;
}

std::string to_hex_block(const std::vector<std::byte>& bytes) {
  std::string s;
  for (std::size_t i = 0; i < bytes.size(); ++i) {
    if (i % 16 == 0) s += fmt::format("{:04x}: ", i);
    s += fmt::format("{:02x}", unsigned(bytes[i]));
    s += (i % 16 == 15 || i + 1 == bytes.size()) ? "\n" : " ";
  }
  return s;
}

}  // namespace posecast::test
