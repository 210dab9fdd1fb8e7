#include "anim/palette.h"

#include "anim/simd.h"

namespace posecast::anim {

bool PaletteJob::Validate() const {
  bool valid = inverse_binds.size() == joint_nodes.size();
  valid &= palette.size() >= joint_nodes.size();
  for (int32_t n : joint_nodes) valid &= n >= 0 && std::size_t(n) < models.size();
  return valid;
}

bool PaletteJob::Run() const {
  if (!Validate()) return false;
  for (std::size_t j = 0; j < joint_nodes.size(); ++j)
    simd::multiply(models[joint_nodes[j]], inverse_binds[j], palette[j]);
  return true;
}

bool PaletteJob::RunReference() const {
  if (!Validate()) return false;
  for (std::size_t j = 0; j < joint_nodes.size(); ++j)
    simd::ref::multiply(models[joint_nodes[j]], inverse_binds[j], palette[j]);
  return true;
}

}  // namespace posecast::anim
