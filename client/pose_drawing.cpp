#include "client/pose_drawing.h"

#include <cmath>

namespace posecast::client {

std::vector<int> joint_parents(std::span<const int16_t> node_parents, std::span<const int32_t> node_joint,
                               std::span<const int32_t> joint_nodes) {
  std::vector<int> out(joint_nodes.size(), -1);
  for (std::size_t j = 0; j < joint_nodes.size(); ++j) {
    for (int p = node_parents[joint_nodes[j]]; p >= 0; p = node_parents[p]) {
      if (node_joint[p] >= 0) {
        out[j] = node_joint[p];
        break;
      }
    }
  }
  return out;
}

std::vector<int> joint_parents(const proto::SkeletonMessage& s) {
  std::vector<int16_t> parents;
  std::vector<int32_t> node_joint, joint_nodes;
  for (const auto& n : s.nodes) parents.push_back(n.parent), node_joint.push_back(n.joint);
  for (const auto& j : s.joints) joint_nodes.push_back(j.node);
  return joint_parents(parents, node_joint, joint_nodes);
}

void set_joints(PoseDrawing& d, std::span<const anim::Mat34> joint_models) {
  d.joints.resize(joint_models.size());
  for (std::size_t j = 0; j < joint_models.size(); ++j)
    d.joints[j] = {joint_models[j](0, 3), joint_models[j](1, 3), joint_models[j](2, 3)};
}

void place_at_world(PoseDrawing& d, const proto::WorldTransform& w) {
  const anim::Quat turn = anim::quat_from_axis_angle({0, 1, 0}, w.yaw);
  const anim::Vec3 lift{0, w.translation.y, 0};
  for (anim::Vec3& p : d.joints) p = anim::rotate(turn, p) + lift;
  for (anim::Vec3& p : d.triangles) p = anim::rotate(turn, p) + lift;
  // World grid lines k s sit at k s - x relative to the avatar: the same set
  // as i s + shift with shift = -x - s round(-x / s), in [-s/2, s/2].
  const auto shift = [](float x) { return float(-double(x) - kFloorSpacing * std::round(-double(x) / kFloorSpacing)); };
  d.floor_shift = {shift(w.translation.x), 0, shift(w.translation.z)};
  d.floor_marks = true;
  d.world = w;
}

void set_skinned_mesh(PoseDrawing& d, const anim::SkinnedMesh& mesh, std::span<const anim::Mat34> palette) {
  std::vector<anim::Vec3> skinned(mesh.positions.size());
  for (std::size_t v = 0; v < mesh.positions.size(); ++v) {
    anim::Vec3 p{};
    for (int k = 0; k < 4; ++k) {
      const float w = mesh.weights[v][k];
      if (w == 0 || mesh.joints[v][k] >= palette.size()) continue;
      p = p + anim::transform_point(palette[mesh.joints[v][k]], mesh.positions[v]) * w;
    }
    skinned[v] = p;
  }
  d.triangles.clear();
  for (uint32_t i : mesh.indices) d.triangles.push_back(skinned[i]);
}

}  // namespace posecast::client
