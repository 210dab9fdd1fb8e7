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
    const uint32_t n = clip.key_count(tr);
    const float* times = clip.key_times(tr);
    const Vec3* v = clip.vec_values.data() + tr.first_value;
    for (uint32_t k = 0; k < n; ++k) {
      box.add(v[k]);
      if (tr.interpolation == Interpolation::kCubicSpline && k + 1 < n) {
        // Hermite -> Bezier: P1 = p0 + td b0 / 3, P2 = p1 - td a1 / 3.
        const float td = times[k + 1] - times[k];
        box.add(v[k] + clip.vec_tangents[tr.first_tangent + k].out * (td / 3));
        box.add(v[k + 1] - clip.vec_tangents[tr.first_tangent + k + 1].in * (td / 3));
      }
    }
  }
  return box;
}

}  // namespace posecast::anim
