#include "vmc/humanoid_bones.h"

#include <cctype>
#include <string>

namespace posecast::vmc {

const std::array<std::string_view, kHumanoidBoneCount> kHumanoidBones = {
    "Hips", "LeftUpperLeg", "RightUpperLeg", "LeftLowerLeg", "RightLowerLeg", "LeftFoot", "RightFoot",
    "Spine", "Chest", "Neck", "Head", "LeftShoulder", "RightShoulder", "LeftUpperArm", "RightUpperArm",
    "LeftLowerArm", "RightLowerArm", "LeftHand", "RightHand", "LeftToes", "RightToes", "LeftEye", "RightEye",
    "Jaw", "LeftThumbProximal", "LeftThumbIntermediate", "LeftThumbDistal", "LeftIndexProximal",
    "LeftIndexIntermediate", "LeftIndexDistal", "LeftMiddleProximal", "LeftMiddleIntermediate",
    "LeftMiddleDistal", "LeftRingProximal", "LeftRingIntermediate", "LeftRingDistal", "LeftLittleProximal",
    "LeftLittleIntermediate", "LeftLittleDistal", "RightThumbProximal", "RightThumbIntermediate",
    "RightThumbDistal", "RightIndexProximal", "RightIndexIntermediate", "RightIndexDistal",
    "RightMiddleProximal", "RightMiddleIntermediate", "RightMiddleDistal", "RightRingProximal",
    "RightRingIntermediate", "RightRingDistal", "RightLittleProximal", "RightLittleIntermediate",
    "RightLittleDistal", "UpperChest"};

namespace {

std::string fold(std::string_view s) {
  std::string out;
  for (char c : s)
    if (std::isalnum(static_cast<unsigned char>(c))) out += char(std::tolower(static_cast<unsigned char>(c)));
  return out;
}

}  // namespace

std::optional<std::size_t> find_humanoid_bone(std::string_view name) {
  for (std::size_t i = 0; i < kHumanoidBones.size(); ++i)
    if (kHumanoidBones[i] == name) return i;
  return std::nullopt;
}

std::optional<std::size_t> find_humanoid_bone_loose(std::string_view name) {
  const std::string key = fold(name);
  if (key.empty()) return std::nullopt;
  for (std::size_t i = 0; i < kHumanoidBones.size(); ++i)
    if (fold(kHumanoidBones[i]) == key) return i;
  return std::nullopt;
}

}  // namespace posecast::vmc
