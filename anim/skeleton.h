#pragma once
// Skeleton: the nodes an avatar evaluates (CONVENTIONS.md 5): the skin's joints
// plus every non-joint "helper" node on the paths between them and up to the
// scene root, stored parents before children (parents[i] < i, root = -1) so
// model space is one forward pass.
#include <cstdint>
#include <string>
#include <vector>

#include "anim/math.h"

namespace posecast::anim {

struct Skeleton {
  std::string skin_name;
  // Per evaluated node, parents first.
  std::vector<std::string> node_names;
  std::vector<int16_t> parents;     // -1 for a root
  std::vector<int32_t> gltf_nodes;  // glTF node index
  std::vector<int32_t> node_joint;  // skin joint index, -1 for helpers
  std::vector<Transform> rest_pose;
  // Per skin joint, in skin.joints order.
  std::vector<int32_t> joint_nodes;  // evaluated node index of joint j
  std::vector<Mat34> inverse_binds;

  std::size_t node_count() const { return parents.size(); }
  std::size_t joint_count() const { return joint_nodes.size(); }
  const std::string& joint_name(std::size_t j) const { return node_names[joint_nodes[j]]; }
};

}  // namespace posecast::anim
