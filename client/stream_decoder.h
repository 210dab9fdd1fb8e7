#pragma once
// StreamDecoder: the client's view of a pose stream. Keeps each avatar's
// SKELETON and decodes its POSE frames with the same decoders the server's
// tests use; rebuilds model space and palettes from local frames.
#include <map>
#include <optional>
#include <string>
#include <vector>

#include <tl/expected.hpp>

#include "anim/math.h"
#include "client/connection.h"
#include "proto/pose_frame.h"
#include "proto/skeleton_message.h"

namespace posecast::client {

struct AvatarView {
  proto::SkeletonMessage skeleton;
  proto::PoseLayout layout;
  // From the SKELETON, for the jobs: per node its parent; per joint its node,
  // its own index (model-space frames are already per joint) and inverse bind.
  std::vector<int16_t> parents;
  std::vector<int32_t> joint_nodes, joint_indices;
  std::vector<anim::Mat34> inverse_binds;
  // The last decoded frame: locals (TRS encodings) or matrices (MAT43, per entry).
  proto::PoseHeader last{};
  bool has_frame = false;
  std::vector<anim::Transform> locals;
  std::vector<anim::Mat34> matrices;
  // World matrices per node (local-space frames), per joint (local and model
  // frames: `has_joint_models`), and the palette of the last frame. All sized
  // at the SKELETON, so decoding a frame allocates nothing.
  std::vector<anim::Mat34> node_models, joint_models, palette;
  bool has_joint_models = false;

  // locals -> node_models -> joint_models and palette; false if the jobs refuse the skeleton.
  bool rebuild_from_locals();
};

struct DecodedFrame {
  AvatarView* avatar;
  proto::PoseHeader header;
};

class StreamDecoder {
 public:
  // SKELETON: stored (nullopt). POSE: decoded (the frame). CONTROL and others: nullopt.
  // A message the decoders refuse is a kProtocol error carrying their ProtoError.
  ClientResult<std::optional<DecodedFrame>> handle(const Message& m);
  AvatarView* find(uint32_t avatar_id);
  const AvatarView* find(uint32_t avatar_id) const;
  std::map<uint32_t, AvatarView>& avatars() { return avatars_; }

 private:
  std::map<uint32_t, AvatarView> avatars_;
};

}  // namespace posecast::client
