// Scene files: the shipped example loads; each bad field is named with the
// file and the avatar.
#include <sys/stat.h>

#include <algorithm>
#include <filesystem>
#include <fstream>

#include <gtest/gtest.h>

#include "anim/rig_document.h"
#include "server/scene.h"

using namespace posecast::server;
namespace fs = std::filesystem;

namespace {

std::string parse_error(const std::string& json) {
  auto r = parse_scene(json, "/x/s.json");
  return r ? std::string("(parsed fine)") : r.error().message;
}

// A fresh folder under the test's temporary directory.
fs::path fresh_dir(const std::string& name) {
  const fs::path dir = fs::path(::testing::TempDir()) / name;
  fs::remove_all(dir);
  fs::create_directories(dir);
  return dir;
}

}  // namespace

TEST(Scene, ShippedExampleLoads) {
  auto specs = read_scene_file(std::string(POSECAST_SOURCE_DIR) + "/scenes/example.json");
  ASSERT_TRUE(specs) << specs.error().message;
  EXPECT_TRUE(specs->warnings.empty());
  ASSERT_EQ(specs->avatars.size(), 5u);
  EXPECT_EQ(specs->avatars[1].rate, 0.5);
  EXPECT_EQ(specs->avatars[3].wrap, posecast::anim::WrapMode::kClamp);
  auto loaded = load_scene(specs->avatars);
  ASSERT_TRUE(loaded) << loaded.error().message;
  EXPECT_EQ((*loaded)[2].clip, 1);   // "wave"
  EXPECT_EQ((*loaded)[4].asset->skins[0].skeleton.joint_count(), 48u);
  EXPECT_EQ((*loaded)[0].asset, (*loaded)[1].asset);  // one import per file
}

// Each avatar keeps the GLB its asset was parsed from, shared with the
// avatars of the same file as the scene names it; its import_key is the
// file's canonical path (a path through ".." has the plain path's) or the
// builtin with its parameters.
TEST(Scene, AvatarsOfOneFileShareItsBytesAsLoaded) {
  const fs::path dir = fresh_dir("scene_glb");
  fs::create_directories(dir / "sub");
  const std::vector<uint8_t> rig = posecast::anim::write_glb(posecast::anim::make_random_rig(6, 2));
  std::ofstream(dir / "rig.glb", std::ios::binary).write(reinterpret_cast<const char*>(rig.data()), std::streamsize(rig.size()));
  const std::string plain = (dir / "rig.glb").string(), dotted = (dir / "sub" / ".." / "rig.glb").string();
  auto s = parse_scene(R"({"avatars":[{"name":"a","file":")" + plain + R"("},{"name":"b","file":")" + dotted +
                           R"("},{"name":"c","file":")" + plain +
                           R"("},{"name":"d","file":"builtin:demo"},{"name":"e","file":"builtin:random","joints":5,"seed":1}]})",
                       "/x/s.json");
  ASSERT_TRUE(s) << s.error().message;
  auto loaded = load_scene(s->avatars);
  ASSERT_TRUE(loaded) << loaded.error().message;
  const auto& l = *loaded;
  for (const auto& a : l) ASSERT_TRUE(a.glb) << a.spec.name;
  EXPECT_EQ(*l[0].glb, rig);
  EXPECT_EQ(*l[1].glb, rig);
  EXPECT_EQ(l[0].glb, l[2].glb);
  EXPECT_EQ(l[0].asset, l[2].asset);
  EXPECT_EQ(import_key(l[0].spec), fs::canonical(plain).string());
  EXPECT_EQ(import_key(l[1].spec), import_key(l[0].spec));
  EXPECT_EQ(l[0].asset->skins[0].skeleton.joint_count(), 6u);
  EXPECT_EQ(*l[3].glb, posecast::anim::write_glb(posecast::anim::make_demo_humanoid()));
  EXPECT_EQ(import_key(l[3].spec), "builtin:demo");
  EXPECT_EQ(*l[4].glb, posecast::anim::write_glb(posecast::anim::make_random_rig(5, 1)));
  EXPECT_EQ(import_key(l[4].spec), "builtin:random joints=5 seed=1");
}

TEST(Scene, RootMotionField) {
  auto s = parse_scene(R"({"avatars":[{"name":"a","file":"builtin:demo","clip":"walk_forward","root_motion":"apply"},
                                      {"name":"b","file":"builtin:demo"}]})", "/x/s.json");
  ASSERT_TRUE(s) << s.error().message;
  EXPECT_TRUE(s->warnings.empty());
  EXPECT_EQ(s->avatars[0].root_motion, posecast::anim::RootMotionMode::kApply);
  EXPECT_EQ(s->avatars[1].root_motion, posecast::anim::RootMotionMode::kOff);  // the default: today's behaviour
  auto loaded = load_scene(s->avatars);
  ASSERT_TRUE(loaded) << loaded.error().message;
  EXPECT_EQ((*loaded)[0].clip, 2);  // walk_forward, appended after walk and wave
  EXPECT_EQ(parse_error(R"({"avatars":[{"name":"a","file":"builtin:demo","root_motion":"on"}]})"),
            "/x/s.json: avatar 0 \"a\": field \"root_motion\" must be \"off\", \"in_place\" or \"apply\"");
  EXPECT_NE(parse_error(R"({"avatars":[{"name":"a","file":"builtin:demo","root_motion":2}]})").find("root_motion"), std::string::npos);
}

TEST(Scene, DemoSceneNamesAndPhases) {
  const auto s = demo_scene(4);
  ASSERT_EQ(s.size(), 4u);
  EXPECT_EQ(s[3].name, "demo-3");
  EXPECT_DOUBLE_EQ(s[2].phase, 0.5);
}

// scenes/demo.json is the package's /etc/posecast/scene.json: the service
// serves what `posecast-server` with no --config serves.
TEST(Scene, ShippedDemoSceneIsTheDefaultScene) {
  auto specs = read_scene_file(std::string(POSECAST_SOURCE_DIR) + "/scenes/demo.json");
  ASSERT_TRUE(specs) << specs.error().message;
  EXPECT_TRUE(specs->warnings.empty());
  const auto expected = demo_scene(4);
  ASSERT_EQ(specs->avatars.size(), expected.size());
  for (std::size_t i = 0; i < expected.size(); ++i) {
    const AvatarSpec& a = specs->avatars[i];
    EXPECT_EQ(a.name, expected[i].name);
    EXPECT_EQ(a.file, expected[i].file);
    EXPECT_EQ(a.clip, expected[i].clip);
    EXPECT_EQ(a.rate, expected[i].rate);
    EXPECT_EQ(a.wrap, expected[i].wrap);
    EXPECT_DOUBLE_EQ(a.phase, expected[i].phase);
  }
  EXPECT_TRUE(load_scene(specs->avatars));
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
  auto missing = load_scene(parse_scene(R"({"avatars": [{"name": "ghost", "file": "nowhere.glb"}]})", "/x/s.json")->avatars);
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.error().message.find("avatar \"ghost\": /x/nowhere.glb: no such file"), std::string::npos)
      << missing.error().message;
  auto clip = load_scene(parse_scene(R"({"avatars": [{"name": "b", "file": "builtin:demo", "clip": "dance"}]})", "s.json")->avatars);
  ASSERT_FALSE(clip);
  EXPECT_NE(clip.error().message.find("avatar \"b\": field \"clip\""), std::string::npos) << clip.error().message;
}

// Issue 9 item 11: integers are range-checked as unsigned 64-bit before they
// are narrowed; 2^32 used to load skin 0 and 2^32 + 5 five joints.
TEST(Scene, HugeIntegersAreRefusedNotWrapped) {
  const struct { const char* field; const char* value; const char* expect; } cases[] = {
      {"skin", "4294967296", "avatar 0 \"a\": field \"skin\" must be an integer in 0..2147483647"},
      {"skin", "18446744073709551615", "field \"skin\" must be an integer in 0..2147483647"},
      {"skin", "2147483648", "field \"skin\" must be an integer in 0..2147483647"},
      {"joints", "4294967301", "avatar 0 \"a\": field \"joints\" must be an integer in 1..1000"},
      {"joints", "1001", "field \"joints\" must be an integer in 1..1000"},
      {"joints", "0", "field \"joints\" must be an integer in 1..1000"},
  };
  for (const auto& c : cases) {
    const std::string json = std::string(R"({"avatars": [{"name": "a", "file": "builtin:random", ")") + c.field +
                             "\": " + c.value + "}]}";
    EXPECT_NE(parse_error(json).find(c.expect), std::string::npos) << json << ": " << parse_error(json);
  }
  auto ok = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:random", "skin": 2147483647, "joints": 1000,
                            "seed": 18446744073709551615}]})", "/x/s.json");
  ASSERT_TRUE(ok) << ok.error().message;
  EXPECT_EQ(ok->avatars[0].skin, 2147483647);
  EXPECT_EQ(ok->avatars[0].joints, 1000);
  EXPECT_EQ(ok->avatars[0].seed, 18446744073709551615u);
}

TEST(Scene, LodAndPriority) {
  auto ok = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo", "lod": 4, "priority": -3},
                                        {"name": "b", "file": "builtin:demo", "lod": "auto", "priority": 1000000},
                                        {"name": "c", "file": "builtin:demo"}]})", "/x/s.json");
  ASSERT_TRUE(ok) << ok.error().message;
  EXPECT_TRUE(ok->warnings.empty());
  EXPECT_EQ(ok->avatars[0].lod, 4);
  EXPECT_EQ(ok->avatars[0].priority, -3);
  EXPECT_EQ(ok->avatars[1].lod, posecast::proto::kLodAuto);
  EXPECT_EQ(ok->avatars[1].priority, 1000000);
  EXPECT_EQ(ok->avatars[2].lod, posecast::proto::kLodAuto);  // the default
  EXPECT_EQ(ok->avatars[2].priority, 0);
  const struct { const char* field; const char* value; const char* expect; } cases[] = {
      {"lod", "3", "avatar 0 \"a\": field \"lod\" must be 1, 2, 4 or \"auto\""},
      {"lod", "\"fast\"", "field \"lod\" must be 1, 2, 4 or \"auto\""},
      {"priority", "1000001", "field \"priority\" must be an integer in -1000000..1000000"},
      {"priority", "-1000001", "field \"priority\" must be an integer in -1000000..1000000"},
      {"priority", "18446744073709551615", "field \"priority\" must be an integer in -1000000..1000000"},  // not -1
      {"priority", "0.5", "field \"priority\" must be an integer"},
  };
  for (const auto& c : cases) {
    const std::string json = std::string(R"({"avatars": [{"name": "a", "file": "builtin:demo", ")") + c.field + "\": " + c.value + "}]}";
    EXPECT_NE(parse_error(json).find(c.expect), std::string::npos) << json << ": " << parse_error(json);
  }
}

TEST(Scene, UnknownFieldsWarnAndLoadingGoesOn) {
  auto r = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo", "colour": "red"},
                                       {"name": "b", "file": "builtin:demo", "rat": 2}],
                           "version": 2})", "/x/s.json");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->avatars.size(), 2u);
  EXPECT_EQ(r->avatars[1].rate, 1.0);  // the misspelt field changed nothing
  const std::vector<std::string> expected = {
      "/x/s.json: unknown field \"version\" ignored",
      "/x/s.json: avatar 0 \"a\": unknown field \"colour\" ignored",
      "/x/s.json: avatar 1 \"b\": unknown field \"rat\" ignored",
  };
  EXPECT_EQ(r->warnings, expected);
}

// Issue 9 items 6 and 11: scene files and avatar files that are not regular
// files are named as such before anything opens them (a FIFO would block).
TEST(Scene, SceneFileThatIsNotARegularFileIsNamed) {
  const fs::path dir = fresh_dir("scene_special");
  const fs::path fifo = dir / "fifo.json";
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  const auto message = [](const fs::path& p) {
    auto r = read_scene_file(p.string());
    return r ? std::string("(parsed fine)") : r.error().message;
  };
  EXPECT_EQ(message(fifo), fifo.string() + ": not a regular file (FIFO)");
  EXPECT_EQ(message(dir), dir.string() + ": is a directory");
  EXPECT_EQ(message("/dev/zero"), "/dev/zero: not a regular file (character device)");
  EXPECT_EQ(message(dir / "none.json"), (dir / "none.json").string() + ": no such file");
  // A sparse file one byte over the limit: refused from its size, never read.
  const fs::path huge = dir / "huge.json";
  std::ofstream(huge).put('{');
  fs::resize_file(huge, kMaxSceneFileBytes + 1);
  EXPECT_EQ(message(huge), huge.string() + ": 16777217 bytes, limit 16 MiB");
  fs::remove_all(dir);
}

TEST(Scene, AvatarFileThatIsNotARegularFileIsNamed) {
  const fs::path dir = fresh_dir("scene_avatar_special");
  ASSERT_EQ(mkfifo((dir / "fifo.glb").c_str(), 0600), 0);
  fs::create_directory(dir / "folder.glb");
  const struct { const char* file; std::string expect; } cases[] = {
      {"fifo.glb", (dir / "fifo.glb").string() + ": not a regular file (FIFO)"},
      {"folder.glb", (dir / "folder.glb").string() + ": is a directory"},
      {"/dev/null", "/dev/null: not a regular file (character device)"},
  };
  for (const auto& c : cases) {
    auto scene = parse_scene(std::string(R"({"avatars": [{"name": "x", "file": ")") + c.file + "\"}]}",
                             (dir / "s.json").string());
    ASSERT_TRUE(scene) << scene.error().message;
    auto loaded = load_scene(scene->avatars);
    ASSERT_FALSE(loaded) << c.file;
    EXPECT_EQ(loaded.error().message, "avatar \"x\": " + c.expect);
  }
  fs::remove_all(dir);
}

namespace posecast::server {
namespace {

TEST(Scene, VmcBonesMapJointNamesToHumanBodyBones) {
  auto r = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo",
                           "vmc_bones": {"mixamorig:Hips": "Hips", "mixamorig:Spine": "Spine"}}]})", "/x/s.json");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_TRUE(r->warnings.empty());
  const std::map<std::string, std::string> want{{"mixamorig:Hips", "Hips"}, {"mixamorig:Spine", "Spine"}};
  EXPECT_EQ(r->avatars[0].vmc_bones, want);
  for (const char* bad : {R"("vmc_bones": ["Hips"])", R"("vmc_bones": {"hips": 1})", R"("vmc_bones": "Hips")"}) {
    auto e = parse_scene(std::string(R"({"avatars": [{"name": "a", "file": "builtin:demo", )") + bad + "}]}", "/x/s.json");
    ASSERT_FALSE(e) << bad;
    EXPECT_NE(e.error().message.find("\"vmc_bones\""), std::string::npos) << e.error().message;
  }
}

}  // namespace
}  // namespace posecast::server

namespace posecast::server {
namespace {

TEST(Scene, VmcOutputsAndVmcSources) {
  auto r = parse_scene(R"({"vmc_out": ["127.0.0.1@a", "[::1]:4000"],
                           "avatars": [{"name": "a", "file": "builtin:demo", "source": {"vmc": {"port": 39540}}}]})",
                       "/x/s.json");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_TRUE(r->warnings.empty());
  ASSERT_EQ(r->vmc_out.size(), 2u);
  EXPECT_EQ(r->vmc_out[0].port, 39539);
  EXPECT_EQ(r->vmc_out[0].avatar, "a");
  EXPECT_EQ(r->vmc_out[1].host, "::1");
  EXPECT_EQ(r->avatars[0].vmc_in_port, std::optional<uint16_t>(39540));
  EXPECT_TRUE(r->avatars[0].vmc_in_allow.empty());
  r = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo",
                                   "source": {"vmc": {"port": 0, "allow": ["192.168.1.20", "studio-pc"]}}}]})", "s.json");
  ASSERT_TRUE(r) << r.error().message;
  EXPECT_EQ(r->avatars[0].vmc_in_allow, (std::vector<std::string>{"192.168.1.20", "studio-pc"}));
  for (const char* bad : {R"("vmc_out": "x:1", )", R"("vmc_out": [7], )", R"("vmc_out": ["h:0"], )"})
    EXPECT_FALSE(parse_scene(std::string("{") + bad + R"("avatars": [{"name": "a", "file": "builtin:demo"}]})", "s.json")) << bad;
  for (const char* bad : {R"({"vmc": {"port": 70000}})", R"({"vmc": 1})", R"({"clip": 0})", R"({"vmc": {"port": 1, "x": 2}})",
                          R"({"vmc": {"allow": ["h"]}})", R"({"vmc": {"port": 1, "allow": "h"}})",
                          R"({"vmc": {"port": 1, "allow": [1]}})", R"({"vmc": {"port": 1, "allow": [""]}})",
                          R"({"vmc": {"port": 1, "allow": ["a","b","c","d","e","f","g","h","i","j","k","l","m","n","o","p","q"]}})"}) {
    auto e = parse_scene(std::string(R"({"avatars": [{"name": "a", "file": "builtin:demo", "source": )") + bad + "}]}", "s.json");
    ASSERT_FALSE(e) << bad;
    EXPECT_NE(e.error().message.find("\"source\""), std::string::npos) << e.error().message;
  }
}

}  // namespace
}  // namespace posecast::server

namespace {
// A mask's weight of the node named `node`.
float mask_weight(const LoadedAvatar& a, const std::string& mask, const std::string& node) {
  const auto& names = a.asset->skins[a.spec.skin].skeleton.node_names;
  const std::size_t n = std::size_t(std::find(names.begin(), names.end(), node) - names.begin());
  for (const NamedMask& m : a.masks)
    if (m.name == mask) return m.weights.at(n);
  ADD_FAILURE() << "no mask " << mask;
  return -1;
}
}  // namespace

TEST(Scene, DemoAvatarHasUpperAndLowerBodyMasks) {
  auto loaded = load_scene(demo_scene(1));
  ASSERT_TRUE(loaded);
  const LoadedAvatar& a = (*loaded)[0];
  ASSERT_EQ(a.masks.size(), 2u);
  // upper_body: the spine and everything above it (demo_avatar.cpp's hierarchy).
  for (const char* n : {"spine", "chest", "chest_upper", "neck", "head", "shoulder.L", "upper_arm.R", "hand.L"})
    EXPECT_EQ(mask_weight(a, "upper_body", n), 1.0f) << n;
  for (const char* n : {"Avatar", "hips", "thigh.L", "shin.R", "toe.L"}) EXPECT_EQ(mask_weight(a, "upper_body", n), 0.0f) << n;
  // lower_body: the hips and legs; the helper root is in neither.
  for (const char* n : {"hips", "thigh.L", "shin.R", "foot.L", "toe.R"}) EXPECT_EQ(mask_weight(a, "lower_body", n), 1.0f) << n;
  for (const char* n : {"Avatar", "spine", "head", "hand.R"}) EXPECT_EQ(mask_weight(a, "lower_body", n), 0.0f) << n;
}

TEST(Scene, MasksCoverSubtreesAndDescendantsOverride) {
  auto r = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo",
      "masks": {"left_arm": {"upper_arm.L": 1, "hand.L": 0.5}, "upper_body": {"head": 1}}}]})", "s.json");
  ASSERT_TRUE(r) << r.error().message;
  auto loaded = load_scene(r->avatars);
  ASSERT_TRUE(loaded) << loaded.error().message;
  const LoadedAvatar& a = (*loaded)[0];
  EXPECT_EQ(a.masks.size(), 3u);  // left_arm, the scene's upper_body (kept over the built-in one), lower_body
  EXPECT_EQ(mask_weight(a, "left_arm", "upper_arm.L"), 1.0f);
  EXPECT_EQ(mask_weight(a, "left_arm", "forearm.L"), 1.0f);
  EXPECT_EQ(mask_weight(a, "left_arm", "hand.L"), 0.5f);
  EXPECT_EQ(mask_weight(a, "left_arm", "shoulder.L"), 0.0f);
  EXPECT_EQ(mask_weight(a, "left_arm", "upper_arm.R"), 0.0f);
  EXPECT_EQ(mask_weight(a, "upper_body", "head"), 1.0f);
  EXPECT_EQ(mask_weight(a, "upper_body", "spine"), 0.0f);
}

TEST(Scene, BadMasksAreNamed) {
  for (const char* masks : {R"("masks": [])", R"("masks": {"m": 1})", R"("masks": {"m": {"head": 2}})",
                            R"("masks": {"m": {"head": -0.1}})", R"("masks": {"m": {"head": "all"}})",
                            R"("masks": {"": {"head": 1}})"}) {
    const std::string e = parse_error(std::string(R"({"avatars": [{"name": "a", "file": "builtin:demo", )") + masks + "}]}");
    EXPECT_NE(e.find("avatar 0 \"a\": field \"masks\""), std::string::npos) << masks << " -> " << e;
  }
  auto r = parse_scene(R"({"avatars": [{"name": "a", "file": "builtin:demo", "masks": {"m": {"tail": 1}}}]})", "s.json");
  ASSERT_TRUE(r);
  auto loaded = load_scene(r->avatars);
  ASSERT_FALSE(loaded);
  EXPECT_NE(loaded.error().message.find("avatar \"a\": field \"masks\": mask \"m\": no node \"tail\""), std::string::npos)
      << loaded.error().message;
}
