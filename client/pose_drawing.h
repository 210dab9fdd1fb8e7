#pragma once
// PoseDrawing: what both renderers draw: joint positions in world space, the
// bone to each joint's nearest joint ancestor (helpers are not drawn), and
// optionally the skinned mesh's triangles.
#include <span>
#include <vector>

#include "anim/gltf_import.h"
#include "anim/math.h"
#include "proto/skeleton_message.h"

namespace posecast::client {

struct PoseDrawing {
  std::vector<anim::Vec3> joints;
  std::vector<int> joint_parents;     // nearest joint ancestor, -1 for none
  std::vector<anim::Vec3> triangles;  // 3 per triangle, world space (empty: no mesh)
};

// Nearest-joint-ancestor table from node parents and node -> joint indices.
std::vector<int> joint_parents(std::span<const int16_t> node_parents, std::span<const int32_t> node_joint,
                               std::span<const int32_t> joint_nodes);
std::vector<int> joint_parents(const proto::SkeletonMessage& s);

// Joint positions from joint world matrices.
void set_joints(PoseDrawing& d, std::span<const anim::Mat34> joint_models);
// Linear blend skinning: v' = sum_i w_i palette[j_i] v.
void set_skinned_mesh(PoseDrawing& d, const anim::SkinnedMesh& mesh, std::span<const anim::Mat34> palette);

}  // namespace posecast::client
