#include "anim/clip_bounds.h"

#include <algorithm>

namespace posecast::anim {

void Box3::add(Vec3 p) {
  min = {std::min(min.x, p.x), std::min(min.y, p.y), std::min(min.z, p.z)};
  max = {std::max(max.x, p.x), std::max(max.y, p.y), std::max(max.z, p.z)};
}

Box3 translation_bounds(const Clip& clip) {
  Box3 box;
  for (const NodeTracks& nt : clip.tracks) {
    const Track& tr = nt.translation;
    for (uint32_t k = 0; k < tr.key_count; ++k) {
      const VecKey& key = clip.vec_keys[tr.first_key + k];
      box.add(key.value);
      if (tr.interpolation == Interpolation::kCubicSpline && k + 1 < tr.key_count) {
        // Hermite -> Bezier: P1 = p0 + td b0 / 3, P2 = p1 - td a1 / 3.
        const VecKey& next = clip.vec_keys[tr.first_key + k + 1];
        const float td = next.time - key.time;
        box.add(key.value + clip.vec_tangents[tr.first_tangent + k].out * (td / 3));
        box.add(next.value - clip.vec_tangents[tr.first_tangent + k + 1].in * (td / 3));
      }
    }
  }
  return box;
}

}  // namespace posecast::anim
