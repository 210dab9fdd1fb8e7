#include "anim/local_to_model.h"

#include <algorithm>

#include "anim/simd.h"
#include "anim/simd_path.h"
#if defined(POSECAST_HAVE_SSE)
#include "anim/simd_avx2.h"
#endif

namespace posecast::anim {

namespace {

const Mat34 kIdentity{};

// Both SIMD paths: the local matrices of a block of W joints at once (no
// dependency between them), then each joint times its parent, in order.
// Parents precede children, so models[p] is final when joint i reads it (also
// when p is in the same block: it was multiplied just before). A parent that
// does not precede its child is refused in the loop rather than in a separate
// pass (the branch is never taken in practice). The last n % W joints go
// through a block of identity-padded copies on the stack. `paired_block`
// may take a whole block first (the AVX2 path's two joints at once); it
// returns false to leave the block to the joint-by-joint loop.
template <int W, typename LocalMatrices, typename Multiply, typename PairedBlock>
[[gnu::always_inline]] inline bool run_blocks(const LocalToModelJob& job, const Mat34& root, LocalMatrices local_matrices,
                                              Multiply multiply, PairedBlock paired_block) {
  const std::size_t n = job.parents.size();
  std::size_t i = 0;
  for (; i + W <= n; i += W) {
    if (paired_block(i)) continue;
    local_matrices(&job.locals[i], &job.models[i]);
    for (std::size_t k = i; k < i + W; ++k) {
      const int p = job.parents[k];
      if (p >= int(k)) [[unlikely]] return false;
      multiply(p >= 0 ? job.models[p] : root, job.models[k], job.models[k]);
    }
  }
  if (i == n) return true;
  Transform tail[W];
  Mat34 tail_locals[W];
  std::copy(job.locals.begin() + i, job.locals.begin() + n, tail);
  local_matrices(tail, tail_locals);
  for (std::size_t k = i; k < n; ++k) {
    const int p = job.parents[k];
    if (p >= int(k)) [[unlikely]] return false;
    multiply(p >= 0 ? job.models[p] : root, tail_locals[k - i], job.models[k]);
  }
  return true;
}

#if defined(POSECAST_HAVE_SSE)
bool run_sse(const LocalToModelJob& job, const Mat34& root) {
  return run_blocks<4>(
      job, root, [](const Transform* t, Mat34* out) { simd::sse::local_matrices4(t, out); },
      [](const Mat34& parent, const Mat34& local, Mat34& out) { simd::sse::multiply(parent, local, out); },
      [](std::size_t) { return false; });
}

// The AVX2 block of eight joints i..i+7 as four pairs (i + k, i + 4 + k),
// each pair's two parent products in one multiply2, the local rows never
// leaving the registers: half the instructions of the parent products, and
// no store and reload of the local matrices. A pair is taken in order
// k = 0..3, so joint i + 4 + k may be the child of any joint before i + k or
// of an earlier high joint i + 4..i + 3 + k, not of i + k..i + 3. A block
// where a parent breaks that (in a chain: joint i + 4 hangs below i + 3)
// goes joint by joint. The test is one branch per block, and a
// skeleton's blocks are the same every tick, so it is predicted.
POSECAST_AVX2 bool run_paired_block_avx2(const LocalToModelJob& job, const Mat34& root, std::size_t i) {
  const int16_t* parents = job.parents.data() + i;
  const int first = int(i);
  bool independent = true;
  for (int k = 0; k < 4; ++k) {
    const int low = parents[k], high = parents[4 + k];
    independent &= low < first + k;
    independent &= high < first + k || (high >= first + 4 && high < first + 4 + k);
  }
  if (!independent) return false;
  const simd::avx2::LocalRows8 locals = simd::avx2::local_rows8(&job.locals[i]);
  for (int k = 0; k < 4; ++k) {
    const int low = parents[k], high = parents[4 + k];
    const __m256 rows[3] = {locals.rows[0][k], locals.rows[1][k], locals.rows[2][k]};
    simd::avx2::multiply2(low >= 0 ? job.models[low] : root, high >= 0 ? job.models[high] : root, rows,
                          job.models[i + k], job.models[i + 4 + k]);
  }
  return true;
}

POSECAST_AVX2 bool run_avx2(const LocalToModelJob& job, const Mat34& root) {
  return run_blocks<8>(
      job, root, [](const Transform* t, Mat34* out) POSECAST_AVX2 { simd::avx2::local_matrices8(t, out); },
      [](const Mat34& parent, const Mat34& local, Mat34& out) POSECAST_AVX2 { simd::avx2::multiply(parent, local, out); },
      [&job, &root](std::size_t i) POSECAST_AVX2 { return run_paired_block_avx2(job, root, i); });
}

#else
// The scalar reference path, joint by joint.
bool run_reference(const LocalToModelJob& job, const Mat34& root) {
  for (std::size_t i = 0; i < job.parents.size(); ++i) {
    const int p = job.parents[i];
    if (p >= int(i)) [[unlikely]] return false;
    simd::ref::multiply(p >= 0 ? job.models[p] : root, job.locals[i], job.models[i]);
  }
  return true;
}
#endif

}  // namespace

bool LocalToModelJob::Validate() const {
  bool valid = locals.size() >= parents.size();
  valid &= models.size() >= parents.size();
  return valid;
}

bool LocalToModelJob::Run() const {
  if (!Validate()) return false;
  const Mat34& root_matrix = root != nullptr ? *root : kIdentity;
#if defined(POSECAST_HAVE_SSE)
  if (simd_path() == SimdPath::kAvx2) return run_avx2(*this, root_matrix);
  return run_sse(*this, root_matrix);
#else
  return run_reference(*this, root_matrix);
#endif
}

}  // namespace posecast::anim
