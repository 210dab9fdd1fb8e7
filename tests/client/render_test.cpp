// Renderers against hand-checked output: a golden ASCII frame of a two-bone
// pose, and PNG pixels where the projection puts the bones.
#include <gtest/gtest.h>
#include <stb_image.h>

#include "client/ascii_renderer.h"
#include "client/png_renderer.h"

using namespace posecast::client;
using posecast::anim::Vec3;

namespace {

// Root at the origin, a bone straight up 1 m, then one 1 m to +X.
PoseDrawing two_bones() {
  PoseDrawing d;
  d.joints = {Vec3{0, 0, 0}, Vec3{0, 1, 0}, Vec3{1, 1, 0}};
  d.joint_parents = {-1, 0, 1};
  return d;
}

ViewBounds bounds_of(const PoseDrawing& d, View v) {
  ViewBounds b;
  for (const auto& p : d.joints) b.add(project(v, p));
  return b;
}

}  // namespace

TEST(AsciiRender, GoldenTwoBoneFrame) {
  // 11 x 6 cells, no margin: scale 10 columns per metre, 5 rows per metre
  // (cells are twice as tall as wide), so (0,0) is column 0 row 5, (0,1)
  // column 0 row 0 and (1,1) column 10 row 0 -- checked by hand.
  const PoseDrawing d = two_bones();
  const Viewport vp = Viewport::fit(bounds_of(d, View::kFront), 11, 6, kCellAspect, 0.0f);
  const std::string expected =
      "o---------o\n"
      "|\n"
      "|\n"
      "|\n"
      "|\n"
      "o";
  EXPECT_EQ(render_ascii(d, View::kFront, vp).to_string(), expected);
}

TEST(AsciiRender, SideAndTopViewsAndDiagonals) {
  // Side view: +Z (forward) goes left. A bone from (0,0,0) to (0,1,1) rises to the left: '\'.
  PoseDrawing d;
  d.joints = {Vec3{0, 0, 0}, Vec3{0, 1, 1}};
  d.joint_parents = {-1, 0};
  const Viewport vp = Viewport::fit(bounds_of(d, View::kSide), 9, 5, kCellAspect, 0.0f);
  const std::string side = render_ascii(d, View::kSide, vp).to_string();
  EXPECT_EQ(side.front(), 'o');  // (0,1,1) projects to the top-left corner
  EXPECT_NE(side.find('\\'), std::string::npos);
  EXPECT_EQ(side.back(), 'o');   // the root at the bottom right
  // Top view: forward (+Z) is down the screen, +X right: (1,0,1) is bottom right.
  PoseDrawing t;
  t.joints = {Vec3{0, 0, 0}, Vec3{1, 0, 1}};
  t.joint_parents = {-1, 0};
  const Viewport tv = Viewport::fit(bounds_of(t, View::kTop), 9, 5, kCellAspect, 0.0f);
  const AsciiFrame top = render_ascii(t, View::kTop, tv);
  EXPECT_EQ(top.rows.front().front(), 'o');
  EXPECT_EQ(top.rows.back().back(), 'o');
  EXPECT_NE(top.to_string().find('\\'), std::string::npos);
}

TEST(PngRender, BonePixelsWhereTheProjectionPutsThem) {
  const PoseDrawing d = two_bones();
  const Viewport vp = Viewport::fit(bounds_of(d, View::kFront), 200, 200, 1.0f, 0.1f);
  PngStyle style;
  style.grid = false;
  const Image img = render_png(d, View::kFront, vp, style);
  auto near = [](Rgb a, Rgb b) { return std::abs(a.r - b.r) < 8 && std::abs(a.g - b.g) < 8 && std::abs(a.b - b.b) < 8; };
  // Scale: 199 * 0.8 px per metre, centred: x = 0 -> column 19.9, x = 1 -> 179.1; y = 1 -> row 19.9.
  const float c0 = vp.col(0), c1 = vp.col(1), r0 = vp.row(0), r1 = vp.row(1);
  EXPECT_NEAR(c0, 19.9f, 0.01f);
  EXPECT_NEAR(r1, 19.9f, 0.01f);
  // Mid-points of both bones are bone-coloured; joints are white.
  EXPECT_TRUE(near(img.at(int(std::lround(c0)), int(std::lround((r0 + r1) / 2))), kBone));
  EXPECT_TRUE(near(img.at(int(std::lround((c0 + c1) / 2)), int(std::lround(r1))), kBone));
  EXPECT_TRUE(near(img.at(int(std::lround(c1)), int(std::lround(r1))), kJoint));
  // Far from every bone: background.
  EXPECT_TRUE(near(img.at(150, 150), kBackground));
  EXPECT_TRUE(near(img.at(199, 199), kBackground));
  EXPECT_TRUE(near(img.at(int(std::lround(c0)) + 10, int(std::lround((r0 + r1) / 2))), kBackground));
  // The file written once decodes to the same pixels.
  const std::string path = ::testing::TempDir() + "/two_bones.png";
  ASSERT_TRUE(img.write_png(path));
  int w, h, n;
  unsigned char* back = stbi_load(path.c_str(), &w, &h, &n, 3);
  ASSERT_NE(back, nullptr);
  EXPECT_EQ(w, 200);
  EXPECT_EQ(h, 200);
  EXPECT_EQ(std::vector<uint8_t>(back, back + w * h * 3), img.pixels());
  stbi_image_free(back);
}

TEST(PngRender, FilledTriangleSilhouette) {
  PoseDrawing d;
  d.joints = {Vec3{0, 0, 0}};
  d.joint_parents = {-1};
  d.triangles = {Vec3{-1, -1, 0}, Vec3{1, -1, 0}, Vec3{0, 1, 0}};
  ViewBounds b;
  for (const auto& p : d.triangles) b.add(project(View::kFront, p));
  const Viewport vp = Viewport::fit(b, 100, 100, 1.0f, 0.0f);
  PngStyle style;
  style.grid = false;
  style.joint_radius_px = 0;
  const Image img = render_png(d, View::kFront, vp, style);
  const Rgb inside = img.at(50, 70), outside = img.at(5, 5);
  EXPECT_NE(inside.b, kBackground.b);  // mesh colour blended over the background
  EXPECT_EQ(outside.b, kBackground.b);
}

// Root motion (PROTOCOL.md §6): the camera follows the avatar. A joint 1 m in
// front of the origin turned by yaw pi/2 (+Z towards +X) lands at +X; the
// world y lifts it; the floor grid moves by minus the world x and z modulo
// 0.5 m: at (1.2, 0, 3.1) the nearest lines sit -0.2 m and -0.1 m away.
TEST(PoseDrawing, PlaceAtWorldTurnsLiftsAndShiftsTheFloor) {
  PoseDrawing d;
  d.joints = {Vec3{0, 1, 1}};
  d.joint_parents = {-1};
  place_at_world(d, {{1.2f, 0.5f, 3.1f}, 1.5707963f});
  EXPECT_NEAR(d.joints[0].x, 1, 1e-6);
  EXPECT_NEAR(d.joints[0].y, 1.5, 1e-6);
  EXPECT_NEAR(d.joints[0].z, 0, 1e-6);
  EXPECT_NEAR(d.floor_shift.x, -0.2, 1e-6);
  EXPECT_NEAR(d.floor_shift.z, -0.1, 1e-6);
  EXPECT_TRUE(d.floor_marks);
  // One step of 0.05 m along +Z moves the floor 0.05 m back.
  PoseDrawing e;
  place_at_world(e, {{1.2f, 0, 3.15f}, 0});
  EXPECT_NEAR(e.floor_shift.z, -0.15, 1e-6);
}

TEST(AsciiRender, FloorMarksOnlyForRootMovedDrawings) {
  // Top view, 2 m square in 41 x 21 cells: the floor crossings show as '.'.
  PoseDrawing d;
  d.joints = {Vec3{-1, 0, -1}, Vec3{1, 0, 1}};
  d.joint_parents = {-1, 0};
  const Viewport vp = Viewport::fit(bounds_of(d, View::kTop), 41, 21, kCellAspect, 0.0f);
  EXPECT_EQ(render_ascii(d, View::kTop, vp).to_string().find('.'), std::string::npos);
  d.floor_marks = true;
  EXPECT_NE(render_ascii(d, View::kTop, vp).to_string().find('.'), std::string::npos);
}
