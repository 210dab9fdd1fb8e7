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
POSECAST_AVX2 bool bake_avx2(const PaletteJob& job) {
  return bake(job, [](const Mat34& a, const Mat34& b, Mat34& out) POSECAST_AVX2 { simd::avx2::multiply(a, b, out); });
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
