#include "client/projection.h"

namespace posecast::client {

bool parse_view(const std::string& s, View& out) {
  if (s == "front") return out = View::kFront, true;
  if (s == "side") return out = View::kSide, true;
  if (s == "top") return out = View::kTop, true;
  if (s == "three-quarter" || s == "3q") return out = View::kThreeQuarter, true;
  return false;
}

Projected project(View v, anim::Vec3 p) {
  switch (v) {
    case View::kFront: return {p.x, p.y, p.z};
    case View::kSide: return {-p.z, p.y, p.x};
    case View::kTop: return {p.x, -p.z, p.y};
    case View::kThreeQuarter: {
      const float yaw = 35.0f * anim::kPi / 180, tilt = 20.0f * anim::kPi / 180;
      const float x = p.x * std::cos(yaw) + p.z * std::sin(yaw);
      const float z = -p.x * std::sin(yaw) + p.z * std::cos(yaw);
      return {x, p.y * std::cos(tilt) - z * std::sin(tilt), z * std::cos(tilt) + p.y * std::sin(tilt)};
    }
  }
  return {p.x, p.y, p.z};
}

Viewport Viewport::fit(const ViewBounds& b, int width, int height, float cell_aspect, float margin) {
  Viewport vp;
  vp.width = width;
  vp.height = height;
  vp.aspect_ = cell_aspect;
  const float bw = std::max(b.max_x - b.min_x, 1e-3f), bh = std::max(b.max_y - b.min_y, 1e-3f);
  const float usable_w = float(width - 1) * (1 - 2 * margin), usable_h = float(height - 1) * (1 - 2 * margin) * cell_aspect;
  vp.scale = std::min(usable_w / bw, usable_h / bh);
  // Centre the bounds.
  vp.offset_x = (b.min_x + b.max_x) / 2 - float(width - 1) / 2 / vp.scale;
  vp.offset_y = (b.min_y + b.max_y) / 2 - float(height - 1) / 2 * cell_aspect / vp.scale;
  return vp;
}

}  // namespace posecast::client
