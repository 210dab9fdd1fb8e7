#pragma once
// ASCII renderer: joints as 'o', bones as '-', '|', '/' or '\' by their slope
// on screen, into a character grid (terminal cells are twice as tall as wide).
#include <string>
#include <vector>

#include "client/pose_drawing.h"
#include "client/projection.h"

namespace posecast::client {

inline constexpr float kCellAspect = 2.0f;

struct AsciiFrame {
  int width = 0, height = 0;
  std::vector<std::string> rows;
  // Rows joined by '\n', trailing spaces trimmed.
  std::string to_string() const;
};

AsciiFrame render_ascii(const PoseDrawing& d, View view, const Viewport& vp);

}  // namespace posecast::client
