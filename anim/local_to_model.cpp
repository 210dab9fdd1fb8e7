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

// The matrix joint k's parent p (< k, checked by the caller) gives it: its
// model, or `root` for a root (p < 0).
[[gnu::always_inline]] inline const Mat34& parent_model(const LocalToModelJob& job, const Mat34& root, int p) {
  return p >= 0 ? job.models[p] : root;
}

// Both SIMD paths: the full blocks of W joints by `block` (false: a parent
// that does not precede its child), then the last n % W joints as the block
// of the last W joints: the joints of it already done are computed again,
// from the same finished parents, so to the same matrices. A skeleton of
// fewer than W joints goes through a block of copies on the stack, one joint
// at a time.
template <int W, typename LocalMatrices, typename Multiply, typename Block>
[[gnu::always_inline]] inline bool run_blocks(const LocalToModelJob& job, const Mat34& root, LocalMatrices local_matrices,
                                              Multiply multiply, Block block) {
  const std::size_t n = job.parents.size();
  std::size_t i = 0;
  for (; i + W <= n; i += W)
    if (!block(i)) [[unlikely]] return false;
  if (i == n) return true;
  if (n >= W) return block(n - W);
  Transform tail[W];
  Mat34 tail_locals[W];
  std::copy(job.locals.begin() + i, job.locals.begin() + n, tail);
  local_matrices(tail, tail_locals);
  for (std::size_t k = i; k < n; ++k) {
    const int p = job.parents[k];
    if (p >= int(k)) [[unlikely]] return false;
    multiply(parent_model(job, root, p), tail_locals[k - i], job.models[k]);
  }
  return true;
}

#if defined(POSECAST_HAVE_SSE)
// The SSE2 block: the local matrices of four joints at once (no dependency
// between them), then each joint times its parent, in order. Parents precede
// children, so models[p] is final when joint k reads it (also when p is in
// the same block: it was multiplied just before). A parent that does not
// precede its child is refused in the loop rather than in a separate pass
// (the branch is never taken in practice).
bool run_sse(const LocalToModelJob& job, const Mat34& root) {
  auto local_matrices = [](const Transform* t, Mat34* out) { simd::sse::local_matrices4(t, out); };
  auto multiply = [](const Mat34& parent, const Mat34& local, Mat34& out) { simd::sse::multiply(parent, local, out); };
  return run_blocks<4>(job, root, local_matrices, multiply, [&](std::size_t i) {
    local_matrices(&job.locals[i], &job.models[i]);
    for (std::size_t k = i; k < i + 4; ++k) {
      const int p = job.parents[k];
      if (p >= int(k)) [[unlikely]] return false;
      multiply(parent_model(job, root, p), job.models[k], job.models[k]);
    }
    return true;
  });
}

// The AVX2 block of eight joints i..i+7: their local rows from the SoA
// kernel as four lane pairs (i + k, i + 4 + k), taken in order k = 0..3,
// each pair's two parent products in one multiply2: half the instructions
// of the products, and the local rows never leave the registers. Joint
// i + 4 + k is ready at step k when its parent is computed by then: a joint
// before i + k, or an earlier high joint that was not put off. One that is
// not (its parent is i + k..i + 3, as in a chain, where joint i + 4 hangs
// below i + 3, or a high joint put off) is put off: its local matrix goes
// to its model slot, and it is multiplied after the four pairs, in order,
// when every joint before it is done. The branch per pair goes the same way
// every tick for a skeleton, so it is predicted. Not inlined: run_blocks
// calls it for the last block too, and one copy of its code computes the
// joints it computes again to the same bits (two inlined copies could
// contract the local matrices' products into FMAs differently).
[[gnu::noinline]] POSECAST_AVX2 bool run_block_avx2(const LocalToModelJob& job, const Mat34& root, std::size_t i) {
  const int16_t* parents = job.parents.data() + i;
  const int first = int(i);
  Mat34* models = job.models.data() + i;
  const simd::avx2::LocalRows8 locals = simd::avx2::local_rows8(&job.locals[i]);
  unsigned put_off = 0;  // bit k: joint i + 4 + k
  for (int k = 0; k < 4; ++k) {
    const int low = parents[k], high = parents[4 + k];
    if (low >= first + k) [[unlikely]] return false;
    const Mat34& low_parent = parent_model(job, root, low);
    const __m256 rows[3] = {locals.rows[0][k], locals.rows[1][k], locals.rows[2][k]};
    const bool high_ready =
        high < first + k || (high >= first + 4 && high < first + 4 + k && (put_off >> (high - first - 4) & 1) == 0);
    if (high_ready) {
      simd::avx2::multiply2(low_parent, parent_model(job, root, high), rows, models[k], models[4 + k]);
      continue;
    }
    simd::avx2::multiply_rows(low_parent, _mm256_castps256_ps128(rows[0]), _mm256_castps256_ps128(rows[1]),
                              _mm256_castps256_ps128(rows[2]), models[k]);
    for (int r = 0; r < 3; ++r) _mm_store_ps(models[4 + k].m + 4 * r, _mm256_extractf128_ps(rows[r], 1));
    put_off |= 1u << k;
  }
  for (int k = 0; k < 4; ++k) {
    if ((put_off >> k & 1) == 0) continue;
    const int high = parents[4 + k];
    if (high >= first + 4 + k) [[unlikely]] return false;
    simd::avx2::multiply(parent_model(job, root, high), models[4 + k], models[4 + k]);
  }
  return true;
}

POSECAST_AVX2 bool run_avx2(const LocalToModelJob& job, const Mat34& root) {
  return run_blocks<8>(
      job, root, [](const Transform* t, Mat34* out) POSECAST_AVX2 { simd::avx2::local_matrices8(t, out); },
      [](const Mat34& parent, const Mat34& local, Mat34& out) POSECAST_AVX2 { simd::avx2::multiply(parent, local, out); },
      [&job, &root](std::size_t i) POSECAST_AVX2 { return run_block_avx2(job, root, i); });
}

#else
// The scalar reference path, joint by joint.
bool run_reference(const LocalToModelJob& job, const Mat34& root) {
  for (std::size_t i = 0; i < job.parents.size(); ++i) {
    const int p = job.parents[i];
    if (p >= int(i)) [[unlikely]] return false;
    simd::ref::multiply(parent_model(job, root, p), job.locals[i], job.models[i]);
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
