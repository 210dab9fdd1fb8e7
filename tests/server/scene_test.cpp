// Scene files: the shipped example loads; each bad field is named with the
// file and the avatar.
#include <gtest/gtest.h>

#include "server/scene.h"

using namespace posecast::server;

TEST(Scene, ShippedExampleLoads) {
  auto specs = read_scene_file(std::string(POSECAST_SOURCE_DIR) + "/scenes/example.json");
  ASSERT_TRUE(specs) << specs.error().message;
  ASSERT_EQ(specs->size(), 5u);
  EXPECT_EQ((*specs)[1].rate, 0.5);
  EXPECT_EQ((*specs)[3].wrap, posecast::anim::WrapMode::kClamp);
  auto loaded = load_scene(*specs);
  ASSERT_TRUE(loaded) << loaded.error().message;
  EXPECT_EQ((*loaded)[2].clip, 1);   // "wave"
  EXPECT_EQ((*loaded)[4].asset->skins[0].skeleton.joint_count(), 48u);
  EXPECT_EQ((*loaded)[0].asset, (*loaded)[1].asset);  // one import per file
}

TEST(Scene, DemoSceneNamesAndPhases) {
  const auto s = demo_scene(4);
  ASSERT_EQ(s.size(), 4u);
  EXPECT_EQ(s[3].name, "demo-3");
  EXPECT_DOUBLE_EQ(s[2].phase, 0.5);
}

TEST(Scene, ErrorsNameFileAvatarAndField) {
  const struct { const char* json; const char* expect; } cases[] = {
      {"{", "s.json: not valid JSON"},
      {"{\"avatars\": 3}", "\"avatars\" array"},
      {"{\"avatars\": []}", "is empty"},
      {"{\"avatars\": [{\"file\": \"builtin:demo\"}]}", "avatar 0: field \"name\""},
      {"{\"avatars\": [{\"name\": \"a\"}]}", "avatar 0 \"a\": field \"file\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:demo\", \"rate\": \"fast\"}]}", "avatar 0 \"a\": field \"rate\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:demo\", \"wrap\": \"bounce\"}]}", "field \"wrap\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:demo\", \"clip\": [1]}]}", "field \"clip\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:demo\", \"skin\": -1}]}", "field \"skin\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:nope\"}]}", "field \"file\""},
      {"{\"avatars\": [{\"name\": \"a\", \"file\": \"builtin:demo\"}, {\"name\": \"a\", \"file\": \"builtin:demo\"}]}",
       "avatar 1 \"a\": duplicate name"},
  };
  for (const auto& c : cases) {
    auto r = parse_scene(c.json, "/x/s.json");
    ASSERT_FALSE(r) << c.json;
    EXPECT_NE(r.error().message.find("/x/s.json"), std::string::npos) << r.error().message;
    EXPECT_NE(r.error().message.find(c.expect), std::string::npos) << r.error().message;
  }
  auto missing = load_scene(*parse_scene(R"({"avatars": [{"name": "ghost", "file": "nowhere.glb"}]})", "/x/s.json"));
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.error().message.find("avatar \"ghost\": /x/nowhere.glb: no such file"), std::string::npos)
      << missing.error().message;
  auto clip = load_scene(*parse_scene(R"({"avatars": [{"name": "b", "file": "builtin:demo", "clip": "dance"}]})", "s.json"));
  ASSERT_FALSE(clip);
  EXPECT_NE(clip.error().message.find("avatar \"b\": field \"clip\""), std::string::npos) << clip.error().message;
}
