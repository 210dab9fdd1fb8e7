#pragma once
// Orthographic views for the renderers (Y up, the avatar faces +Z):
//  front: camera in front looking along -Z (the avatar's left, +X, on the right)
//  side:  camera at +X looking along -X (the avatar faces left)
//  top:   camera above looking down, +Z (forward) towards the bottom
//  three-quarter (PNG default): turned 35 deg about Y and tilted 20 deg down,
//  so the ground grid reads as a grid.
// Screen coordinates: x right, y up, in world units; ViewBounds maps them to
// pixels or character cells keeping the aspect ratio.
#include <algorithm>
#include <cmath>
#include <string>

#include "anim/math.h"

namespace posecast::client {

enum class View { kFront, kSide, kTop, kThreeQuarter };

bool parse_view(const std::string& s, View& out);

struct Projected {
  float x, y, depth;  // depth: larger is nearer the camera
};

Projected project(View v, anim::Vec3 p);

struct ViewBounds {
  float min_x = 1e30f, min_y = 1e30f, max_x = -1e30f, max_y = -1e30f;
  void add(Projected p) {
    min_x = std::min(min_x, p.x), max_x = std::max(max_x, p.x);
    min_y = std::min(min_y, p.y), max_y = std::max(max_y, p.y);
  }
  bool empty() const { return min_x > max_x; }
};

// World-screen -> raster: fits `b` (plus a margin) into w x h cells whose
// height is `cell_aspect` times their width (2 for terminal characters).
struct Viewport {
  float scale = 1, offset_x = 0, offset_y = 0;
  int width = 0, height = 0;
  static Viewport fit(const ViewBounds& b, int width, int height, float cell_aspect, float margin = 0.08f);
  // Column and row (row 0 at the top), as floats for anti-aliasing.
  float col(float x) const { return (x - offset_x) * scale; }
  float row(float y) const { return float(height) - 1 - (y - offset_y) * scale / aspect_; }
  float aspect_ = 1;
};

}  // namespace posecast::client
