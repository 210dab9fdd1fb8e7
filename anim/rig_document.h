#pragma once
// RigDocument: an offline, writer-side description of a skinned rig (nodes,
// one skin, animations, an optional skinned mesh) that gltf_export turns into
// a .glb. Used for the built-in demo avatar and for random test rigs.
#include <array>
#include <cstdint>
#include <string>
#include <vector>

#include "anim/clip.h"
#include "anim/math.h"

namespace posecast::anim {

struct RigNode {
  std::string name;
  int parent = -1;  // index into RigDocument::nodes, must be < own index
  Transform rest;
  bool joint = true;
};

enum class RigPath { kTranslation, kRotation, kScale };

struct RigChannel {
  int node = 0;
  RigPath path = RigPath::kRotation;
  Interpolation interpolation = Interpolation::kLinear;
  std::vector<float> times;
  std::vector<float> values;  // 3 or 4 floats per key (x3 for CUBICSPLINE: in, value, out)
};

struct RigAnimation {
  std::string name;
  std::vector<RigChannel> channels;
};

struct RigMesh {
  std::vector<Vec3> positions;  // bind space
  std::vector<std::array<uint16_t, 4>> joints;  // skin joint indices
  std::vector<std::array<float, 4>> weights;
  std::vector<uint16_t> indices;
};

struct RigDocument {
  std::string skin_name;
  std::vector<RigNode> nodes;  // parents first
  std::vector<RigAnimation> animations;
  RigMesh mesh;  // empty positions: no mesh

  // Skin joints in node order (nodes with joint == true).
  std::vector<int> joint_nodes() const;
  // Rest-pose world matrix of every node.
  std::vector<Mat34> rest_world() const;
};

// Serialises as binary glTF (deterministic bytes). Inverse bind matrices are
// the inverses of the joints' rest world matrices.
std::vector<uint8_t> write_glb(const RigDocument& doc);

// The built-in demo avatar: a 22-joint humanoid under a helper root, a
// seamlessly looping "walk" (clip 0, in place: the hips sway around x = 0,
// z = 0), a "wave" (clip 1) and "walk_forward" (clip 2: the walk with the
// hips advancing along +Z at kDemoStrideSpeed, for root motion), and a
// low-poly skinned body.
inline constexpr double kDemoStrideSpeed = 1.2;  // metres per second
RigDocument make_demo_humanoid();

// A random rig for tests: `joints` joints in a random hierarchy under an
// animated helper root plus one helper between joints, non-uniform scales,
// LINEAR / STEP / CUBICSPLINE channels. Same seed, same rig.
RigDocument make_random_rig(int joints, uint64_t seed);

}  // namespace posecast::anim
