#pragma once
// PoseDrawing: what both renderers draw: joint positions in world space, the
// bone to each joint's nearest joint ancestor (helpers are not drawn), and
// optionally the skinned mesh's triangles.
#include <span>
#include <vector>

#include "anim/gltf_import.h"
#include "anim/math.h"
#include "proto/pose_frame.h"
#include "proto/skeleton_message.h"

namespace posecast::client {

struct PoseDrawing {
  std::vector<anim::Vec3> joints;
  std::vector<int> joint_parents;     // nearest joint ancestor, -1 for none
  std::vector<anim::Vec3> triangles;  // 3 per triangle, world space (empty: no mesh)
  // Root motion (place_at_world): the camera follows the avatar, so the
  // floor moves instead. The floor grid (0.5 m spacing) is drawn shifted by
  // this, in [-0.25, 0.25) per axis; `floor_marks` also draws it in ASCII.
  anim::Vec3 floor_shift{};
  bool floor_marks = false;
  // The world transform of the frame drawn (for the status line).
  proto::WorldTransform world{};
};

inline constexpr float kFloorSpacing = 0.5f;  // metres between grid lines

// A root-moved frame (PROTOCOL.md §6) drawn by a camera that follows it:
// joints and mesh (set first) are turned by the world yaw about the
// avatar's origin and raised by the world y, and the floor grid is shifted
// by minus the world x and z modulo the spacing, so a walk shows as the
// floor passing under the avatar and the view never has to refit.
void place_at_world(PoseDrawing& d, const proto::WorldTransform& w);

// Nearest-joint-ancestor table from node parents and node -> joint indices.
std::vector<int> joint_parents(std::span<const int16_t> node_parents, std::span<const int32_t> node_joint,
                               std::span<const int32_t> joint_nodes);
std::vector<int> joint_parents(const proto::SkeletonMessage& s);

// Joint positions from joint world matrices.
void set_joints(PoseDrawing& d, std::span<const anim::Mat34> joint_models);
// Linear blend skinning: v' = sum_i w_i palette[j_i] v.
void set_skinned_mesh(PoseDrawing& d, const anim::SkinnedMesh& mesh, std::span<const anim::Mat34> palette);

}  // namespace posecast::client
