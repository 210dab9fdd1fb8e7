// Writes the seed corpora: messages the encoders produce (every type, every
// encoding and space of the demo avatar) for the frame fuzzer, control
// requests for the parser fuzzer, and generated avatars (GLB, and the same as
// JSON .gltf with the buffer in a data: URI) for the glTF import fuzzer, and
// runs of UDP datagrams (a keyframe, deltas, acks) for the datagram fuzzer.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include <nlohmann/json.hpp>

#include "anim/pose.h"
#include "fuzz/fuzz_layout.h"
#include "proto/control.h"
#include "proto/handshake.h"
#include "proto/udp_datagram.h"

using namespace posecast;

namespace {

void write(const std::filesystem::path& dir, const std::string& name, std::span<const std::byte> bytes) {
  std::ofstream(dir / name, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

void write(const std::filesystem::path& dir, const std::string& name, const std::vector<uint8_t>& bytes) {
  write(dir, name, std::as_bytes(std::span(bytes)));
}

void write(const std::filesystem::path& dir, const std::string& name, const std::vector<std::byte>& bytes) {
  write(dir, name, std::span<const std::byte>(bytes));
}

std::string base64(std::span<const uint8_t> in) {
  static constexpr char kAlphabet[] = "ABCDEFGHIJKLMNOPQRSTUVWXYZabcdefghijklmnopqrstuvwxyz0123456789+/";
  std::string out;
  for (std::size_t i = 0; i < in.size(); i += 3) {
    const uint32_t n = uint32_t(in[i]) << 16 | (i + 1 < in.size() ? uint32_t(in[i + 1]) << 8 : 0u) |
                       (i + 2 < in.size() ? uint32_t(in[i + 2]) : 0u);
    out += kAlphabet[n >> 18 & 63];
    out += kAlphabet[n >> 12 & 63];
    out += i + 1 < in.size() ? kAlphabet[n >> 6 & 63] : '=';
    out += i + 2 < in.size() ? kAlphabet[n & 63] : '=';
  }
  return out;
}

uint32_t read_u32le(const std::vector<uint8_t>& b, std::size_t at) {
  return uint32_t(b[at]) | uint32_t(b[at + 1]) << 8 | uint32_t(b[at + 2]) << 16 | uint32_t(b[at + 3]) << 24;
}

// The GLB our writer emits (header, JSON chunk, BIN chunk) as a .gltf whose
// one buffer is a data: URI, so the fuzzer also starts from the JSON path.
std::vector<uint8_t> glb_to_gltf(const std::vector<uint8_t>& glb) {
  const std::size_t json_len = read_u32le(glb, 12);
  const std::size_t bin_at = 20 + json_len;
  const std::size_t bin_len = read_u32le(glb, bin_at);
  auto doc = nlohmann::json::parse(glb.begin() + 20, glb.begin() + std::ptrdiff_t(bin_at));
  doc["buffers"][0]["uri"] =
      "data:application/octet-stream;base64," + base64(std::span(glb).subspan(bin_at + 8, bin_len));
  const std::string text = doc.dump();
  return {text.begin(), text.end()};
}

// udp_datagram_fuzz's input: datagrams each behind a u16 length. A keyframe
// of the demo walk, then deltas of the next frames against it and against
// each other, then an ack; and each datagram alone.
void write_udp_seeds(const std::filesystem::path& dir, const anim::SkinAsset& skin, const proto::PoseLayout& layout) {
  anim::SkeletonPose pose(skin.skeleton);
  const proto::FixedScales f(layout.quantization);
  std::vector<std::vector<proto::QuantizedNode>> frames;
  for (int i = 0; i < 4; ++i) {
    anim::update_pose(skin.skeleton, skin.clips[0], 0.3f + float(i) / 30.0f, pose);
    std::vector<proto::QuantizedNode> q;
    for (uint16_t n = 0; n < layout.node_count; ++n)
      q.push_back(proto::quantize_node(layout.quantization, f, pose.locals[n], layout.rest_translations[n]));
    frames.push_back(std::move(q));
  }
  std::vector<std::byte> run;
  std::byte buf[proto::kMaxDatagramBytes];
  auto append = [&](std::span<const std::byte> d, const std::string& name) {
    write(dir, name, d);
    run.push_back(std::byte(uint8_t(d.size())));
    run.push_back(std::byte(uint8_t(d.size() >> 8)));
    run.insert(run.end(), d.begin(), d.end());
  };
  for (uint32_t i = 0; i < frames.size(); ++i) {
    const uint16_t age = i == 0 ? 0 : i == 3 ? 2 : 1;
    const proto::PoseDatagramHeader h{.token = 1, .avatar_id = 0, .sequence = 100 + i, .tick = 900 + i,
                                      .encoding = age ? proto::Encoding::kDelta : proto::Encoding::kTrsQ,
                                      .baseline_age = age, .sample_time = 0.3f, .node_count = layout.node_count,
                                      .range_first = 0, .range_count = layout.node_count};
    const auto base = age ? std::span<const proto::QuantizedNode>(frames[i - age]) : std::span<const proto::QuantizedNode>{};
    append(std::span(buf).first(*proto::encode_pose_datagram(layout, h, frames[i], base, buf)), "pose_" + std::to_string(i));
  }
  proto::AckDatagram ack{.token = 1, .packet_sequence = 1, .count = 1};
  ack.entries[0] = {0, 103, 0b111};
  append(std::span(buf).first(*proto::encode(ack, buf)), "ack");
  write(dir, "session", run);
}

}  // namespace

int main(int argc, char** argv) {
  const bool help = argc == 2 && (std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h");
  if (argc != 5 || help) {
    std::fprintf(help ? stdout : stderr,
                 "usage: fuzz_make_corpus FRAME_DIR CONTROL_DIR GLTF_DIR UDP_DIR\n"
                 "Writes the seed corpora of frame_decoder_fuzz, control_parser_fuzz, gltf_import_fuzz and\n"
                 "udp_datagram_fuzz (see fuzz/README.md).\n");
    return help ? 0 : 2;
  }
  const std::filesystem::path frames = argv[1], control = argv[2], gltf = argv[3], udp = argv[4];
  std::filesystem::create_directories(frames);
  std::filesystem::create_directories(control);
  std::filesystem::create_directories(gltf);
  std::filesystem::create_directories(udp);
  // Small rigs keep each execution fast; the seeds cover helpers, non-uniform
  // scales and all three interpolations (make_random_rig), plus a skinned mesh.
  const std::vector<uint8_t> demo = anim::write_glb(anim::make_demo_humanoid());
  write(gltf, "demo.glb", demo);
  write(gltf, "demo.gltf", glb_to_gltf(demo));
  for (const int joints : {1, 3, 8}) {
    const std::vector<uint8_t> rig = anim::write_glb(anim::make_random_rig(joints, uint64_t(joints)));
    write(gltf, "random_" + std::to_string(joints) + ".glb", rig);
    write(gltf, "random_" + std::to_string(joints) + ".gltf", glb_to_gltf(rig));
  }
  std::vector<std::byte> buf(1 << 20);
  write(frames, "hello", std::span(buf).first(*proto::encode(proto::Hello{1, 1, "fuzz"}, buf)));
  write(frames, "welcome", std::span(buf).first(*proto::encode(proto::Welcome{}, buf)));
  const proto::SkeletonMessage& sk = fuzz::demo_skeleton();
  const std::size_t sk_size = *proto::encode(sk, buf);
  write(frames, "skeleton", std::span(buf).first(sk_size));
  const auto asset = *anim::import_gltf_memory(demo, "demo.glb");
  anim::SkeletonPose pose(asset.skins[0].skeleton);
  anim::update_pose(asset.skins[0].skeleton, asset.skins[0].clips[0], 0.3f, pose);
  const proto::PoseLayout layout = proto::PoseLayout::from(sk);
  const struct { proto::Encoding e; proto::Space s; const char* name; } combos[] = {
      {proto::Encoding::kMat43F32, proto::Space::kPalette, "pose_mat43_palette"},
      {proto::Encoding::kMat43F32, proto::Space::kLocal, "pose_mat43_local"},
      {proto::Encoding::kTrsF32, proto::Space::kLocal, "pose_trs_f32"},
      {proto::Encoding::kTrsQ, proto::Space::kLocal, "pose_trs_q"}};
  for (const auto& c : combos) {
    const proto::PoseHeader h{.avatar_id = 0, .sequence = 9, .tick = 99, .encoding = c.e, .space = c.s, .sample_time = 0.3f};
    const std::size_t n = *proto::encode_pose(layout, h, {pose.locals, pose.palette}, std::span(buf).subspan(sk_size));
    write(frames, c.name, std::span(buf).subspan(sk_size, n));
    write(frames, std::string(c.name) + "_after_skeleton", std::span(buf).first(sk_size + n));  // a session
    // Root moved (PROTOCOL.md §6): the world block after the header.
    proto::PoseHeader moved = h;
    moved.flags = proto::kPoseFlagRootMoved;
    moved.world = {{1.5f, 0, -2}, 1.5707964f};
    const std::size_t m = *proto::encode_pose(layout, moved, {pose.locals, pose.palette}, std::span(buf).subspan(sk_size));
    write(frames, std::string(c.name) + "_root_moved_after_skeleton", std::span(buf).first(sk_size + m));
  }
  write_udp_seeds(udp, asset.skins[0], layout);
  const char* requests[] = {R"({"type":"list","id":1})", R"({"type":"subscribe","avatars":"*"})",
                            R"({"type":"subscribe","avatars":["demo-0",1],"encoding":"MAT43_F32","space":"model","rate_divisor":2})",
                            R"({"type":"unsubscribe","avatars":"demo-0"})",
                            R"({"type":"set","avatar":"demo-0","clip":"wave","rate":0.5,"paused":false,"seek":1.5})",
                            R"({"type":"set","avatar":"demo-0","clip":"walk_forward","root_motion":"apply"})",
                            R"({"type":"stats"})"};
  int i = 0;
  for (const char* r : requests) {
    const std::string_view t(r);
    write(control, "request_" + std::to_string(i++), std::as_bytes(std::span(t.data(), t.size())));
  }
  // A whole CONTROL message of nested arrays (issue 9: it overflowed the
  // stack). Its size also makes libFuzzer try inputs up to 64 KiB at once
  // rather than growing its length limit from a few bytes.
  const std::string deep = "{\"a\":" + std::string((proto::kMaxControlBytes - 6) / 2, '[') +
                           std::string((proto::kMaxControlBytes - 6) / 2, ']') + "}";
  write(control, "deep_nesting", std::as_bytes(std::span(deep.data(), deep.size())));
  return 0;
}
