#pragma once
// Builds the SKELETON message of an avatar from the imported asset: the
// evaluated nodes, inverse binds, clips, and TRS_Q bounds covering every clip.
#include <string>

#include "anim/gltf_import.h"
#include "proto/skeleton_message.h"

namespace posecast::proto {

SkeletonMessage describe_avatar(const anim::SkinAsset& skin, const std::vector<std::string>& clip_names,
                                uint32_t avatar_id, std::string avatar_name, std::string source);

// Bounds of every local translation over all clips (and the rest pose),
// padded so a value on the boundary is not clamped by rounding.
QuantizationInfo quantization_for(const anim::SkinAsset& skin);

}  // namespace posecast::proto
