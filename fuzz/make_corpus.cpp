// Writes the seed corpora: messages the encoders produce (every type, every
// encoding and space of the demo avatar) for the frame fuzzer, and control
// requests for the parser fuzzer.
#include <cstdio>
#include <filesystem>
#include <fstream>
#include <string>
#include <vector>

#include "anim/pose.h"
#include "fuzz/fuzz_layout.h"
#include "proto/control.h"
#include "proto/handshake.h"

using namespace posecast;

namespace {

void write(const std::filesystem::path& dir, const std::string& name, std::span<const std::byte> bytes) {
  std::ofstream(dir / name, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

}  // namespace

int main(int argc, char** argv) {
  const bool help = argc == 2 && (std::string(argv[1]) == "--help" || std::string(argv[1]) == "-h");
  if (argc != 3 || help) {
    std::fprintf(help ? stdout : stderr,
                 "usage: fuzz_make_corpus FRAME_DIR CONTROL_DIR\n"
                 "Writes the seed corpora of frame_decoder_fuzz and control_parser_fuzz (see fuzz/README.md).\n");
    return help ? 0 : 2;
  }
  const std::filesystem::path frames = argv[1], control = argv[2];
  std::filesystem::create_directories(frames);
  std::filesystem::create_directories(control);
  std::vector<std::byte> buf(1 << 20);
  write(frames, "hello", std::span(buf).first(*proto::encode(proto::Hello{1, 1, "fuzz"}, buf)));
  write(frames, "welcome", std::span(buf).first(*proto::encode(proto::Welcome{}, buf)));
  const proto::SkeletonMessage& sk = fuzz::demo_skeleton();
  const std::size_t sk_size = *proto::encode(sk, buf);
  write(frames, "skeleton", std::span(buf).first(sk_size));
  const auto asset = *anim::import_gltf_memory(anim::write_glb(anim::make_demo_humanoid()), "demo.glb");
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
  }
  const char* requests[] = {R"({"type":"list","id":1})", R"({"type":"subscribe","avatars":"*"})",
                            R"({"type":"subscribe","avatars":["demo-0",1],"encoding":"MAT43_F32","space":"model","rate_divisor":2})",
                            R"({"type":"unsubscribe","avatars":"demo-0"})",
                            R"({"type":"set","avatar":"demo-0","clip":"wave","rate":0.5,"paused":false,"seek":1.5})",
                            R"({"type":"stats"})"};
  int i = 0;
  for (const char* r : requests) {
    const std::string_view t(r);
    write(control, "request_" + std::to_string(i++), std::as_bytes(std::span(t.data(), t.size())));
  }
  return 0;
}
