#include "anim/palette.h"

#include "anim/simd.h"

namespace posecast::anim {

bool PaletteJob::Validate() const {
  bool valid = inverse_binds.size() == joint_nodes.size();
  valid &= palette.size() >= joint_nodes.size();
  return valid;
}

namespace {

// Joint indices are checked in the loop (one predictable compare) rather than
// in a separate pass.
template <typename Multiply>
bool bake(const PaletteJob& job, Multiply multiply) {
  if (!job.Validate()) return false;
  for (std::size_t j = 0; j < job.joint_nodes.size(); ++j) {
    const auto n = std::size_t(uint32_t(job.joint_nodes[j]));  // negative -> huge: refused below
    if (n >= job.models.size()) [[unlikely]] return false;
    multiply(job.models[n], job.inverse_binds[j], job.palette[j]);
  }
  return true;
}

}  // namespace

bool PaletteJob::Run() const {
  return bake(*this, [](const Mat34& a, const Mat34& b, Mat34& out) { simd::multiply(a, b, out); });
}

bool PaletteJob::RunReference() const {
  return bake(*this, [](const Mat34& a, const Mat34& b, Mat34& out) { simd::ref::multiply(a, b, out); });
}

}  // namespace posecast::anim
