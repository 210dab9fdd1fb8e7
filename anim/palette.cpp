#include "anim/palette.h"

#include "anim/simd.h"
#include "anim/simd_path.h"
#if defined(POSECAST_HAVE_SSE)
#include "anim/simd_avx2.h"
#endif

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
[[gnu::always_inline]] inline bool bake(const PaletteJob& job, Multiply multiply) {
  if (!job.Validate()) return false;
  for (std::size_t j = 0; j < job.joint_nodes.size(); ++j) {
    const auto n = std::size_t(uint32_t(job.joint_nodes[j]));  // negative -> huge: refused below
    if (n >= job.models.size()) [[unlikely]] return false;
    multiply(job.models[n], job.inverse_binds[j], job.palette[j]);
  }
  return true;
}

#if defined(POSECAST_HAVE_SSE)
// Two joints per multiply2 (no joint depends on another here), the last odd
// one alone: the same products bit for bit, half the instructions.
POSECAST_AVX2 bool bake_avx2(const PaletteJob& job) {
  if (!job.Validate()) return false;
  const std::size_t joints = job.joint_nodes.size();
  std::size_t j = 0;
  for (; j + 2 <= joints; j += 2) {
    const auto n0 = std::size_t(uint32_t(job.joint_nodes[j])), n1 = std::size_t(uint32_t(job.joint_nodes[j + 1]));
    if (n0 >= job.models.size() || n1 >= job.models.size()) [[unlikely]] return false;
    const float* b0 = job.inverse_binds[j].m;
    const float* b1 = job.inverse_binds[j + 1].m;
    const __m256 binds[3] = {simd::avx2::load_lanes(b0, b1), simd::avx2::load_lanes(b0 + 4, b1 + 4),
                             simd::avx2::load_lanes(b0 + 8, b1 + 8)};
    simd::avx2::multiply2(job.models[n0], job.models[n1], binds, job.palette[j], job.palette[j + 1]);
  }
  if (j == joints) return true;
  const auto n = std::size_t(uint32_t(job.joint_nodes[j]));
  if (n >= job.models.size()) [[unlikely]] return false;
  simd::avx2::multiply(job.models[n], job.inverse_binds[j], job.palette[j]);
  return true;
}
#endif

}  // namespace

bool PaletteJob::Run() const {
#if defined(POSECAST_HAVE_SSE)
  if (simd_path() == SimdPath::kAvx2) return bake_avx2(*this);
#endif
  return bake(*this, [](const Mat34& a, const Mat34& b, Mat34& out) { simd::multiply(a, b, out); });
}

bool PaletteJob::RunReference() const {
  return bake(*this, [](const Mat34& a, const Mat34& b, Mat34& out) { simd::ref::multiply(a, b, out); });
}

}  // namespace posecast::anim
