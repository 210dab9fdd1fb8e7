#pragma once
// Software rasteriser: draws into an RGB pixel buffer in memory (anti-aliased
// thick lines, discs, filled triangles, a ground grid) and writes it once
// with stb_image_write, never pixel by pixel through a slow API.
#include <cstdint>
#include <string>
#include <vector>

#include "client/pose_drawing.h"
#include "client/projection.h"

namespace posecast::client {

struct Rgb {
  uint8_t r, g, b;
};

inline constexpr Rgb kBackground{24, 26, 30}, kGrid{62, 66, 76}, kMesh{70, 110, 160}, kBone{240, 196, 72},
    kJoint{250, 250, 250};

class Image {
 public:
  Image(int width, int height, Rgb fill);
  int width() const { return w_; }
  int height() const { return h_; }
  Rgb at(int x, int y) const;
  void blend(int x, int y, Rgb c, float alpha);
  // Segment of half-width `radius`, coverage from the distance to it.
  void line(float x0, float y0, float x1, float y1, float radius, Rgb c);
  void disc(float cx, float cy, float radius, Rgb c);
  void triangle(float x0, float y0, float x1, float y1, float x2, float y2, Rgb c, float alpha);
  bool write_png(const std::string& path) const;
  const std::vector<uint8_t>& pixels() const { return px_; }

 private:
  int w_, h_;
  std::vector<uint8_t> px_;
};

struct PngStyle {
  float bone_radius_px = 2.5f, joint_radius_px = 4.0f;
  bool grid = true;
};

// The pose seen from `view`, fitted by `vp` (cell aspect 1).
Image render_png(const PoseDrawing& d, View view, const Viewport& vp, const PngStyle& style = {});

}  // namespace posecast::client
