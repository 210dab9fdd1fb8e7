#include "anim/local_to_model.h"

#include "anim/simd.h"

namespace posecast::anim {

namespace {
const Mat34 kIdentity{};
}

bool LocalToModelJob::Validate() const {
  bool valid = locals.size() >= parents.size();
  valid &= models.size() >= parents.size();
  return valid;
}

bool LocalToModelJob::Run() const {
  if (!Validate()) return false;
  const Mat34* root_matrix = root != nullptr ? root : &kIdentity;
  const std::size_t n = parents.size();
  for (std::size_t i = 0; i < n; ++i) {
    const int p = parents[i];
    // Parents precede children, so models[p] is final; roots multiply the root.
    // A parent that does not precede its child is refused here rather than in
    // a separate pass over the hierarchy (the branch is never taken in practice).
    if (p >= int(i)) [[unlikely]] return false;
    const Mat34& parent = p >= 0 ? models[p] : *root_matrix;
    simd::multiply(parent, locals[i], models[i]);
  }
  return true;
}

}  // namespace posecast::anim
