#pragma once
// The worked examples of proto/PROTOCOL.md, built by the encoders from fixed
// values. protocol_doc_test checks that the document's hex dumps are exactly
// these bytes and that the decoders read them back.
#include <cstddef>
#include <string>
#include <vector>

#include "proto/pose_frame.h"
#include "proto/skeleton_message.h"
#include "proto/trs_q.h"

namespace posecast::test {

struct ProtocolExample {
  std::string name;
  std::vector<std::byte> bytes;
};

// A two-joint skeleton under one helper: root (helper) -> hip -> knee.
proto::SkeletonMessage example_skeleton();
// The root-moved examples' world transform: (1.5, 0, -2), yaw pi/2.
proto::WorldTransform example_world();
// Its pose: hip turned 90 degrees about Z, knee at its rest translation.
std::vector<anim::Transform> example_locals();
// The frame after it (UDP delta example): the hip turned on to 1.58 rad.
std::vector<anim::Transform> example_next_locals();
std::vector<proto::QuantizedNode> example_quantized(const std::vector<anim::Transform>& locals);
std::vector<ProtocolExample> protocol_examples();
std::string to_hex_block(const std::vector<std::byte>& bytes);

}  // namespace posecast::test
