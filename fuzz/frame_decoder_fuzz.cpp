// Fuzzes the binary decoders as a client meets them: a byte stream split into
// messages, each decoded by type. A SKELETON that decodes becomes the layout
// for the POSE frames after it, as in a real session.
#include <cstddef>
#include <cstdint>
#include <span>
#include <vector>

#include "fuzz/fuzz_layout.h"
#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"

using namespace posecast;

extern "C" int LLVMFuzzerTestOneInput(const uint8_t* data, std::size_t size) {
  std::span<const std::byte> in(reinterpret_cast<const std::byte*>(data), size);
  proto::PoseLayout layout = proto::PoseLayout::from(fuzz::demo_skeleton());
  std::vector<anim::Transform> locals(proto::kMaxWireNodes);
  std::vector<anim::Mat34> mats(proto::kMaxWireNodes);
  while (!in.empty()) {
    auto msg = proto::split_message(in);
    if (!msg) break;
    switch (msg->header.type) {
      case proto::MessageType::kHello: { proto::Hello h; (void)proto::decode(msg->body, h); break; }
      case proto::MessageType::kWelcome: { proto::Welcome w; (void)proto::decode(msg->body, w); break; }
      case proto::MessageType::kControl: (void)proto::parse_reply(proto::control_text(msg->body)); break;
      case proto::MessageType::kSkeleton: {
        proto::SkeletonMessage s;
        if (proto::decode(msg->body, s)) layout = proto::PoseLayout::from(s);
        break;
      }
      case proto::MessageType::kPose: (void)proto::decode_pose(layout, msg->body, {locals, mats}); break;
    }
    in = in.subspan(msg->total);
  }
  return 0;
}
