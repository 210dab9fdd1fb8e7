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

// Joint j's model matrix, or null when its node index is outside `models`
// (a negative one converts to a huge one). Checked per joint (one
// predictable compare) rather than in a separate pass.
[[gnu::always_inline]] inline const Mat34* joint_model(const PaletteJob& job, std::size_t j) {
  const auto n = std::size_t(uint32_t(job.joint_nodes[j]));
  return n < job.models.size() ? &job.models[n] : nullptr;
}

template <typename Multiply>
[[gnu::always_inline]] inline bool bake(const PaletteJob& job, Multiply multiply) {
  if (!job.Validate()) return false;
  for (std::size_t j = 0; j < job.joint_nodes.size(); ++j) {
    const Mat34* model = joint_model(job, j);
    if (model == nullptr) [[unlikely]] return false;
    multiply(*model, job.inverse_binds[j], job.palette[j]);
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
    const Mat34 *m0 = joint_model(job, j), *m1 = joint_model(job, j + 1);
    if (m0 == nullptr || m1 == nullptr) [[unlikely]] return false;
    const float* b0 = job.inverse_binds[j].m;
    const float* b1 = job.inverse_binds[j + 1].m;
    const __m256 binds[3] = {simd::avx2::load_lanes(b0, b1), simd::avx2::load_lanes(b0 + 4, b1 + 4),
                             simd::avx2::load_lanes(b0 + 8, b1 + 8)};
    simd::avx2::multiply2(*m0, *m1, binds, job.palette[j], job.palette[j + 1]);
  }
  if (j == joints) return true;
  const Mat34* model = joint_model(job, j);
  if (model == nullptr) [[unlikely]] return false;
  simd::avx2::multiply(*model, job.inverse_binds[j], job.palette[j]);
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
