#pragma once
// SKELETON: everything a client needs to rebuild model space and palettes
// from local TRS frames, and to decode TRS_Q (CONVENTIONS.md 5).
#include <span>
#include <string>
#include <vector>

#include "anim/math.h"
#include "proto/result.h"

namespace posecast::proto {

struct SkeletonNode {
  int16_t parent = -1;     // index into nodes, < own index; -1 = root
  int32_t gltf_node = 0;   // node index in the source file
  int16_t joint = -1;      // skin joint index, -1 = helper
  std::string name;
  anim::Transform rest;
};

struct SkeletonJoint {
  uint16_t node = 0;  // index into nodes
  anim::Mat34 inverse_bind;
};

struct ClipInfo {
  uint16_t index = 0;  // animation index in the source file
  std::string name;
  float duration = 0;
};

struct QuantizationInfo {
  uint8_t rotation_bits = 15;
  uint8_t translation_bits = 16;
  anim::Vec3 translation_min{}, translation_max{};  // bounds of every local translation over every clip
};

struct SkeletonMessage {
  uint32_t avatar_id = 0;
  std::string avatar_name;
  std::string source;  // file name of the glTF the avatar plays (no directories)
  std::string skin_name;
  std::vector<SkeletonNode> nodes;    // parents first
  std::vector<SkeletonJoint> joints;  // skin.joints order
  std::vector<ClipInfo> clips;
  QuantizationInfo quantization;
};

std::size_t measure(const SkeletonMessage& m);
Result<std::size_t> encode(const SkeletonMessage& m, std::span<std::byte> out);
// Validates every count, index, string and float; allocates only after the
// count has been checked against the bytes that remain.
Result<void> decode(std::span<const std::byte> body, SkeletonMessage& m);

}  // namespace posecast::proto
