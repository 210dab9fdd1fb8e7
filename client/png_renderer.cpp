#include "client/png_renderer.h"

#include <algorithm>
#include <cmath>

#include <stb_image_write.h>

namespace posecast::client {

Image::Image(int width, int height, Rgb fill) : w_(width), h_(height), px_(std::size_t(width) * height * 3) {
  for (std::size_t i = 0; i < px_.size(); i += 3) px_[i] = fill.r, px_[i + 1] = fill.g, px_[i + 2] = fill.b;
}

Rgb Image::at(int x, int y) const {
  const std::size_t i = (std::size_t(y) * w_ + x) * 3;
  return {px_[i], px_[i + 1], px_[i + 2]};
}

void Image::blend(int x, int y, Rgb c, float a) {
  if (x < 0 || y < 0 || x >= w_ || y >= h_ || a <= 0) return;
  a = std::min(a, 1.0f);
  uint8_t* p = &px_[(std::size_t(y) * w_ + x) * 3];
  p[0] = uint8_t(std::lround(p[0] + (c.r - p[0]) * a));
  p[1] = uint8_t(std::lround(p[1] + (c.g - p[1]) * a));
  p[2] = uint8_t(std::lround(p[2] + (c.b - p[2]) * a));
}

void Image::line(float x0, float y0, float x1, float y1, float radius, Rgb c) {
  const int xa = int(std::floor(std::min(x0, x1) - radius - 1)), xb = int(std::ceil(std::max(x0, x1) + radius + 1));
  const int ya = int(std::floor(std::min(y0, y1) - radius - 1)), yb = int(std::ceil(std::max(y0, y1) + radius + 1));
  const float dx = x1 - x0, dy = y1 - y0, len2 = dx * dx + dy * dy;
  for (int y = std::max(ya, 0); y <= std::min(yb, h_ - 1); ++y) {
    for (int x = std::max(xa, 0); x <= std::min(xb, w_ - 1); ++x) {
      const float px = float(x) - x0, py = float(y) - y0;
      const float t = len2 > 0 ? std::clamp((px * dx + py * dy) / len2, 0.0f, 1.0f) : 0.0f;
      const float ex = px - t * dx, ey = py - t * dy;
      blend(x, y, c, radius + 0.5f - std::sqrt(ex * ex + ey * ey));  // 1 px of anti-aliasing at the edge
    }
  }
}

void Image::disc(float cx, float cy, float radius, Rgb c) { line(cx, cy, cx, cy, radius, c); }

void Image::triangle(float x0, float y0, float x1, float y1, float x2, float y2, Rgb c, float alpha) {
  const float area = (x1 - x0) * (y2 - y0) - (x2 - x0) * (y1 - y0);
  if (std::fabs(area) < 1e-6f) return;
  const int xa = std::max(0, int(std::floor(std::min({x0, x1, x2})))), xb = std::min(w_ - 1, int(std::ceil(std::max({x0, x1, x2}))));
  const int ya = std::max(0, int(std::floor(std::min({y0, y1, y2})))), yb = std::min(h_ - 1, int(std::ceil(std::max({y0, y1, y2}))));
  for (int y = ya; y <= yb; ++y) {
    for (int x = xa; x <= xb; ++x) {
      const float px = float(x), py = float(y);
      const float w0 = ((x1 - px) * (y2 - py) - (x2 - px) * (y1 - py)) / area;
      const float w1 = ((x2 - px) * (y0 - py) - (x0 - px) * (y2 - py)) / area;
      const float w2 = 1 - w0 - w1;
      if (w0 >= 0 && w1 >= 0 && w2 >= 0) blend(x, y, c, alpha);
    }
  }
}

bool Image::write_png(const std::string& path) const {
  return stbi_write_png(path.c_str(), w_, h_, 3, px_.data(), w_ * 3) != 0;
}

Image render_png(const PoseDrawing& d, View view, const Viewport& vp, const PngStyle& style) {
  Image img(vp.width, vp.height, kBackground);
  auto to_px = [&](anim::Vec3 p) {
    const Projected q = project(view, p);
    return std::pair{vp.col(q.x), vp.row(q.y)};
  };
  if (style.grid) {  // the ground plane y = 0, 4 m square, 0.5 m spacing (shifted under a walking avatar)
    const anim::Vec3 s = d.floor_shift;
    for (int i = -4; i <= 4; ++i) {
      const float v = float(i) * kFloorSpacing;
      const auto [ax, ay] = to_px({v + s.x, 0, -2});
      const auto [bx, by] = to_px({v + s.x, 0, 2});
      const auto [cx, cy] = to_px({-2, 0, v + s.z});
      const auto [dx, dy] = to_px({2, 0, v + s.z});
      img.line(ax, ay, bx, by, 0.6f, kGrid);
      img.line(cx, cy, dx, dy, 0.6f, kGrid);
    }
  }
  for (std::size_t t = 0; t + 2 < d.triangles.size(); t += 3) {
    const auto [x0, y0] = to_px(d.triangles[t]);
    const auto [x1, y1] = to_px(d.triangles[t + 1]);
    const auto [x2, y2] = to_px(d.triangles[t + 2]);
    img.triangle(x0, y0, x1, y1, x2, y2, kMesh, 0.85f);
  }
  for (std::size_t j = 0; j < d.joints.size(); ++j) {
    if (d.joint_parents[j] < 0) continue;
    const auto [x0, y0] = to_px(d.joints[d.joint_parents[j]]);
    const auto [x1, y1] = to_px(d.joints[j]);
    img.line(x0, y0, x1, y1, style.bone_radius_px, kBone);
  }
  for (const anim::Vec3& p : d.joints) {
    const auto [x, y] = to_px(p);
    img.disc(x, y, style.joint_radius_px, kJoint);
  }
  return img;
}

}  // namespace posecast::client
