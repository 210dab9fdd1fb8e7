#include "client/ascii_renderer.h"

#include <cmath>

namespace posecast::client {

std::string AsciiFrame::to_string() const {
  std::string s;
  for (std::size_t r = 0; r < rows.size(); ++r) {
    std::string row = rows[r];
    while (!row.empty() && row.back() == ' ') row.pop_back();
    s += row;
    if (r + 1 < rows.size()) s += '\n';
  }
  return s;
}

AsciiFrame render_ascii(const PoseDrawing& d, View view, const Viewport& vp) {
  AsciiFrame f;
  f.width = vp.width;
  f.height = vp.height;
  f.rows.assign(std::size_t(vp.height), std::string(std::size_t(vp.width), ' '));
  auto put = [&](long c, long r, char ch) {
    if (c >= 0 && r >= 0 && c < f.width && r < f.height) f.rows[std::size_t(r)][std::size_t(c)] = ch;
  };
  if (d.floor_marks) {  // the floor grid's crossings, so a walk shows as the floor passing by
    for (int i = -4; i <= 4; ++i)
      for (int k = -4; k <= 4; ++k) {
        const Projected q = project(view, {float(i) * kFloorSpacing + d.floor_shift.x, 0, float(k) * kFloorSpacing + d.floor_shift.z});
        put(std::lround(vp.col(q.x)), std::lround(vp.row(q.y)), '.');
      }
  }
  std::vector<std::pair<float, float>> cells;
  for (const anim::Vec3& p : d.joints) {
    const Projected q = project(view, p);
    cells.push_back({vp.col(q.x), vp.row(q.y)});
  }
  for (std::size_t j = 0; j < d.joints.size(); ++j) {
    const int p = d.joint_parents[j];
    if (p < 0) continue;
    const auto [c0, r0] = cells[p];
    const auto [c1, r1] = cells[j];
    const float dc = c1 - c0, dr = r1 - r0;
    // Slope as seen: a row is kCellAspect columns tall.
    const float angle = std::atan2(std::fabs(dr) * kCellAspect, std::fabs(dc)) * 180.0f / anim::kPi;
    const char ch = angle < 22.5f ? '-' : angle > 67.5f ? '|' : ((dc > 0) == (dr > 0) ? '\\' : '/');
    const int steps = int(std::ceil(std::max(std::fabs(dc), std::fabs(dr))));
    for (int s = 1; s < steps; ++s) {
      const float t = float(s) / float(steps);
      put(std::lround(c0 + dc * t), std::lround(r0 + dr * t), ch);
    }
  }
  for (const auto& [c, r] : cells) put(std::lround(c), std::lround(r), 'o');
  return f;
}

}  // namespace posecast::client
