#pragma once
// Unity's HumanBodyBones, the bone names VMC's /VMC/Ext/Bone/Pos carries
// (https://protocol.vmc.info/ , Unity's HumanBodyBones enum without LastBone).
#include <array>
#include <optional>
#include <string_view>

namespace posecast::vmc {

inline constexpr std::size_t kHumanoidBoneCount = 55;
extern const std::array<std::string_view, kHumanoidBoneCount> kHumanoidBones;

// The bone whose name matches exactly (VMC names are case-sensitive), or nothing.
std::optional<std::size_t> find_humanoid_bone(std::string_view name);
// The bone whose name matches ignoring case and every character that is not
// a letter or digit ("left_upper_arm", "leftUpperArm" -> LeftUpperArm).
std::optional<std::size_t> find_humanoid_bone_loose(std::string_view name);

}  // namespace posecast::vmc
