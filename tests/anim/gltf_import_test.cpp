// glTF import + the whole pose pipeline against an independent reference
// (tests/support/reference_eval: tinygltf + GLM, naive) on the generated demo
// avatar, random rigs (LINEAR/STEP/CUBICSPLINE, helpers, non-uniform scale) and
// the Khronos samples in ../shared/assets when that folder exists.
#include <filesystem>
#include <fstream>
#include <map>

#include <glm/gtc/type_ptr.hpp>
#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/playback.h"
#include "anim/pose.h"
#include "anim/rig_document.h"
#include "tests/support/gltf_fixture.h"
#include "tests/support/reference_eval.h"
#include "tests/support/simd_paths.h"

using namespace posecast::anim;
using posecast::test::ReferenceEvaluator;

namespace {

std::string write_temp(const std::string& name, const std::vector<uint8_t>& bytes) {
  const auto path = std::filesystem::temp_directory_path() / ("posecast_test_" + std::to_string(::getpid()) + "_" + name);
  std::ofstream(path, std::ios::binary).write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
  return path.string();
}

// Max abs error (relative to magnitude above 1) of palette and world matrices
// of every joint at the given times, pipeline vs reference.
float compare_with_reference(const std::string& path, int skin, int clip, const std::vector<float>& times) {
  auto asset = import_gltf_file(path);
  EXPECT_TRUE(asset) << (asset ? "" : asset.error().message);
  if (!asset) return 1e9f;
  const ReferenceEvaluator ref(path);
  const SkinAsset& s = asset->skins[skin];
  SkeletonPose pose(s.skeleton);
  float worst = 0;
  for (float t : times) {
    EXPECT_TRUE(update_pose(s.skeleton, s.clips[clip], t, pose));
    const auto ref_palette = ref.palette(skin, clip, t);
    const auto ref_world = ref.world(skin, clip, t);
    for (std::size_t j = 0; j < s.skeleton.joint_count(); ++j) {
      float p[16], w[16];
      to_column_major(pose.palette[j], p);
      to_column_major(pose.models[s.skeleton.joint_nodes[j]], w);
      for (int i = 0; i < 16; ++i) {
        const float rp = glm::value_ptr(ref_palette[j])[i], rw = glm::value_ptr(ref_world[j])[i];
        worst = std::max(worst, std::fabs(p[i] - rp) / std::max(1.0f, std::fabs(rp)));
        worst = std::max(worst, std::fabs(w[i] - rw) / std::max(1.0f, std::fabs(rw)));
      }
    }
  }
  return worst;
}

std::vector<float> times_over(float duration, int n) {
  std::vector<float> t;
  for (int i = 0; i <= n; ++i) t.push_back(duration * float(i) / float(n) * 1.05f - 0.01f);  // past both ends
  return t;
}

}  // namespace

TEST(GltfImport, HandCheckedFixture) {
  const auto f = posecast::test::minimal_skinned_fixture();
  auto asset = import_gltf_memory(f.bytes(), "fixture.gltf");
  ASSERT_TRUE(asset) << asset.error().message;
  const SkinAsset& s = asset->skins[0];
  ASSERT_EQ(s.skeleton.joint_count(), 2u);
  ASSERT_EQ(s.skeleton.node_count(), 3u);  // root is a helper
  EXPECT_EQ(s.skeleton.node_joint[0], -1);
  EXPECT_EQ(s.skeleton.joint_name(1), "j1");
  ASSERT_EQ(s.clips.size(), 1u);
  EXPECT_EQ(s.clips[0].name, "move");
  EXPECT_FLOAT_EQ(s.clips[0].duration, 2.0f);
  SkeletonPose pose(s.skeleton);
  ASSERT_TRUE(update_pose(s.skeleton, s.clips[0], 1.0f, pose));
  // t = 1: j0 turned 90 deg about Z (rotation keys end at 1); j1 at (0, 2, 0) locally.
  // world(j1) = T(0,0,1) * Rz(90) * T(0,2,0) -> origin at (-2, 0, 1).
  const Mat34& w1 = pose.models[s.skeleton.joint_nodes[1]];
  EXPECT_NEAR(w1(0, 3), -2.0f, 1e-6f);
  EXPECT_NEAR(w1(1, 3), 0.0f, 1e-6f);
  EXPECT_NEAR(w1(2, 3), 1.0f, 1e-6f);
  // palette(j1) = world * T(0,-1,-1): maps the bind position (0,1,1) to the posed one.
  const Vec3 p = transform_point(pose.palette[1], {0, 1, 1});
  EXPECT_NEAR(p.x, -2.0f, 1e-6f);
  EXPECT_NEAR(p.y, 0.0f, 1e-6f);
  EXPECT_NEAR(p.z, 1.0f, 1e-6f);
  // t = 0.5: j0 at 45 degrees.
  ASSERT_TRUE(update_pose(s.skeleton, s.clips[0], 0.5f, pose));
  EXPECT_LT(angle_between(pose.locals[1].rotation, quat_from_axis_angle({0, 0, 1}, kPi / 4)), 1e-6f);
  EXPECT_FLOAT_EQ(pose.locals[2].translation.y, 1.5f);
}

TEST(GltfImport, DemoHumanoidIsDeterministicAndMatchesReference) {
  const std::vector<uint8_t> a = write_glb(make_demo_humanoid()), b = write_glb(make_demo_humanoid());
  EXPECT_EQ(a, b);
  const std::string path = write_temp("demo.glb", a);
  auto asset = import_gltf_file(path);
  ASSERT_TRUE(asset) << asset.error().message;
  const SkinAsset& s = asset->skins[0];
  EXPECT_GE(s.skeleton.joint_count(), 20u);
  EXPECT_LE(s.skeleton.joint_count(), 60u);
  ASSERT_EQ(s.clips.size(), 3u);
  EXPECT_EQ(s.clips[0].name, "walk");
  EXPECT_EQ(s.clips[1].name, "wave");
  EXPECT_EQ(s.clips[2].name, "walk_forward");
  EXPECT_FLOAT_EQ(s.clips[0].duration, 1.0f);
  EXPECT_FLOAT_EQ(s.clips[1].duration, 2.0f);
  EXPECT_FLOAT_EQ(s.clips[2].duration, 1.0f);
  ASSERT_TRUE(s.mesh.has_value());
  for (const auto& w : s.mesh->weights) EXPECT_NEAR(w[0] + w[1] + w[2] + w[3], 1.0f, 1e-6f);
  EXPECT_LT(compare_with_reference(path, 0, 0, times_over(1.0f, 47)), 2e-5f);
  EXPECT_LT(compare_with_reference(path, 0, 1, times_over(2.0f, 31)), 2e-5f);
  EXPECT_LT(compare_with_reference(path, 0, 2, times_over(1.0f, 47)), 2e-5f);
  // The walk loops seamlessly: the pose just before the end equals the pose at 0.
  SkeletonPose p0(s.skeleton), p1(s.skeleton);
  update_pose(s.skeleton, s.clips[0], 0.0f, p0);
  update_pose(s.skeleton, s.clips[0], wrap_time(1.0, 1.0, WrapMode::kLoop), p1);
  for (std::size_t j = 0; j < s.skeleton.joint_count(); ++j)
    for (int i = 0; i < 12; ++i) EXPECT_EQ(p0.palette[j].m[i], p1.palette[j].m[i]);
  std::filesystem::remove(path);
}

// On every SIMD path the jobs can take (sampling, model space and palette
// differ per path): the pipeline against the independent reference.
TEST(GltfImport, RandomRigsMatchReference) {
  for (const SimdPath simd : posecast::test::kAllSimdPaths) {
    const posecast::anim::ScopedSimdPath forced(simd);
    if (!forced.ok()) continue;  // not in this build or CPU (SimdPath.ChoiceFollowsTheCpuAndCanBeForced checks which)
    for (uint64_t seed = 1; seed <= 6; ++seed) {
      const RigDocument doc = make_random_rig(seed % 2 ? 16 : 64, seed);
      const std::string path = write_temp("rig" + std::to_string(seed) + ".glb", write_glb(doc));
      auto asset = import_gltf_file(path);
      ASSERT_TRUE(asset) << asset.error().message;
      EXPECT_EQ(asset->skins[0].skeleton.joint_count(), seed % 2 ? 16u : 64u);
      EXPECT_EQ(asset->skins[0].skeleton.node_count(), asset->skins[0].skeleton.joint_count() + 2);  // two helpers
      for (int clip = 0; clip < 2; ++clip) {
        const float d = asset->skins[0].clips[clip].duration;
        EXPECT_LT(compare_with_reference(path, 0, clip, times_over(std::max(d, 0.1f), 61)), 5e-5f)
            << to_string(simd) << " seed " << seed << " clip " << clip;
      }
      std::filesystem::remove(path);
    }
  }
}

TEST(GltfImport, KhronosSamplesWhenPresent) {
  const std::filesystem::path dir = POSECAST_SHARED_ASSETS;
  if (!std::filesystem::exists(dir)) GTEST_SKIP() << "no " << dir;
  // From ../shared/assets/README.md (Khronos validator-checked).
  const struct { const char* file; std::size_t joints; std::vector<std::pair<std::string, float>> clips; } cases[] = {
      {"RiggedSimple/RiggedSimple.glb", 2, {{"", 2.0833f}}},
      {"RiggedFigure/RiggedFigure.glb", 19, {{"", 1.25f}}},
      {"CesiumMan/CesiumMan.glb", 19, {{"", 2.0f}}},
      {"SimpleSkin/SimpleSkin.gltf", 2, {{"", 5.5f}}},
      {"Fox/Fox.glb", 24, {{"Survey", 3.4167f}, {"Walk", 0.7083f}, {"Run", 1.1583f}}},
      {"BrainStem/BrainStem.glb", 18, {{"", 34.88f}}},
  };
  for (const auto& c : cases) {
    const std::string path = (dir / c.file).string();
    if (!std::filesystem::exists(path)) continue;
    auto asset = import_gltf_file(path);
    ASSERT_TRUE(asset) << asset.error().message;
    const SkinAsset& s = asset->skins[0];
    EXPECT_EQ(s.skeleton.joint_count(), c.joints) << c.file;
    ASSERT_EQ(s.clips.size(), c.clips.size()) << c.file;
    for (std::size_t i = 0; i < c.clips.size(); ++i) {
      EXPECT_EQ(s.clips[i].name, c.clips[i].first) << c.file;
      EXPECT_NEAR(s.clips[i].duration, c.clips[i].second, 1e-4f) << c.file;
      EXPECT_LT(compare_with_reference(path, 0, int(i), times_over(s.clips[i].duration, 23)), 1e-4f) << c.file;
    }
  }
}

namespace {

using nlohmann::json;

// The humanoid fixture with one VRM extension; the import must succeed whatever it holds.
GltfAsset import_with_extensions(const json& extensions) {
  auto f = posecast::test::humanoid_fixture();
  f.doc["extensions"] = extensions;
  auto asset = import_gltf_memory(f.bytes(), "vrm.gltf");
  EXPECT_TRUE(asset) << asset.error().message;
  return asset ? std::move(*asset) : GltfAsset{};
}

// VRM bone name -> node name, from what import kept.
std::map<std::string, std::string> declared_bones(const GltfAsset& a) {
  std::map<std::string, std::string> out;
  if (a.skins.empty()) return out;
  const Skeleton& sk = a.skins[0].skeleton;
  for (const HumanoidBone& b : sk.humanoid_bones) out[b.name] = sk.node_names[b.node];
  return out;
}

bool has_warning(const GltfAsset& a, const std::string& part) {
  for (const std::string& w : a.warnings)
    if (w.find(part) != std::string::npos) return true;
  return false;
}

}  // namespace

// VRM 1.0: extensions.VRMC_vrm.humanoid.humanBones = {name: {node: N}}. The
// expected pairs are the fixture's node names, read off gltf_fixture.cpp.
TEST(GltfImportVrm, Vrm1HumanBones) {
  const auto a = import_with_extensions(
      {{"VRMC_vrm", {{"specVersion", "1.0"},
                     {"humanoid", {{"humanBones", {{"hips", {{"node", 1}}}, {"spine", {{"node", 3}}},
                                                   {"leftThumbMetacarpal", {{"node", 4}}},
                                                   {"leftThumbProximal", {{"node", 5}}}}}}}}}});
  ASSERT_EQ(a.skins.size(), 1u);
  EXPECT_EQ(a.skins[0].skeleton.humanoid_extension, HumanoidExtension::kVrm1);
  EXPECT_EQ(declared_bones(a), (std::map<std::string, std::string>{{"hips", "J_Bip_C_Hips"},
                                                                   {"spine", "J_Bip_C_Spine"},
                                                                   {"leftThumbMetacarpal", "J_Bip_L_Thumb1"},
                                                                   {"leftThumbProximal", "J_Bip_L_Thumb2"}}));
  EXPECT_TRUE(a.warnings.empty());
}

// VRM 0.x: extensions.VRM.humanoid.humanBones = [{bone, node}].
TEST(GltfImportVrm, Vrm0HumanBones) {
  const auto a = import_with_extensions(
      {{"VRM", {{"humanoid", {{"humanBones", {{{"bone", "hips"}, {"node", 1}}, {{"bone", "chest"}, {"node", 6}},
                                              {{"bone", "leftThumbProximal"}, {"node", 4}}}}}}}}});
  ASSERT_EQ(a.skins.size(), 1u);
  EXPECT_EQ(a.skins[0].skeleton.humanoid_extension, HumanoidExtension::kVrm0);
  EXPECT_EQ(declared_bones(a), (std::map<std::string, std::string>{
                                   {"hips", "J_Bip_C_Hips"}, {"chest", "chest"}, {"leftThumbProximal", "J_Bip_L_Thumb1"}}));
}

// Every malformed part is a named warning that drops that bone (or the whole
// declaration); the file still imports and plays.
TEST(GltfImportVrm, MalformedDeclarationsAreWarnings) {
  auto v1 = [](json bones) { return json{{"VRMC_vrm", {{"humanoid", {{"humanBones", bones}}}}}}; };
  auto v0 = [](json bones) { return json{{"VRM", {{"humanoid", {{"humanBones", bones}}}}}}; };
  {
    const auto a = import_with_extensions(v1({{"hips", {{"node", 1}}},
                                              {"spine", {{"node", 99}}},          // out of range
                                              {"chest", {{"node", -1}}},          // negative
                                              {"neck", {{"node", "3"}}},          // a string
                                              {"head", {{"node", 2.5}}},          // not an integer
                                              {"jaw", 7},                         // not an object
                                              {"leftEye", {{"index", 2}}},        // no node
                                              {"rightEye", {{"node", 7}}}}));     // Prop: in no skin
    EXPECT_EQ(declared_bones(a), (std::map<std::string, std::string>{{"hips", "J_Bip_C_Hips"}}));
    EXPECT_TRUE(has_warning(a, "VRMC_vrm humanoid bone \"spine\": node 99 out of range (file has 8 nodes)"));
    EXPECT_TRUE(has_warning(a, "VRMC_vrm humanoid bone \"chest\": node -1 out of range"));
    for (const char* bone : {"neck", "head", "jaw", "leftEye"})
      EXPECT_TRUE(has_warning(a, "VRMC_vrm humanoid bone \"" + std::string(bone) + "\": no integer \"node\"")) << bone;
    EXPECT_FALSE(has_warning(a, "rightEye"));  // a valid node outside this skin is simply not the skin's
  }
  {
    const auto a = import_with_extensions(v0({{{"bone", "hips"}, {"node", 1}},
                                              {{"bone", "hips"}, {"node", 2}},    // the same bone twice
                                              {{"bone", "spine"}, {"node", 1}},   // the same node twice
                                              {{"node", 3}},                      // no bone name
                                              {{"bone", 5}, {"node", 3}},         // bone not a string
                                              "neck"}));                          // not an object
    EXPECT_EQ(declared_bones(a), (std::map<std::string, std::string>{{"hips", "J_Bip_C_Hips"}}));
    EXPECT_TRUE(has_warning(a, "VRM humanoid bone \"hips\": listed twice (nodes 1 and 2); the first is kept"));
    EXPECT_TRUE(has_warning(a, "VRM humanoid bone \"spine\": node 1 is already bone \"hips\""));
    for (int i : {3, 4, 5})
      EXPECT_TRUE(has_warning(a, "VRM humanoid humanBones[" + std::to_string(i) + "]: no \"bone\" string")) << i;
  }
  // The whole declaration: wrong container types, missing parts, too many bones.
  json many = json::array();
  for (int i = 0; i < 65; ++i) many.push_back({{"bone", std::string("b").append(std::to_string(i))}, {"node", 1}});
  const std::pair<json, std::string> whole[] = {
      {v1(json::array({1, 2})), "VRMC_vrm humanoid ignored: humanBones is not an object"},
      {v0({{"hips", {{"node", 1}}}}), "VRM humanoid ignored: humanBones is not an array"},
      {json{{"VRMC_vrm", {{"humanoid", 3}}}}, "VRMC_vrm humanoid ignored: no humanoid object"},
      {json{{"VRM", {{"humanoid", {{"armStretch", 0.05}}}}}}, "VRM humanoid ignored: no humanBones"},
      {v0(many), "VRM humanoid ignored: 65 bones (limit 64)"},
  };
  for (const auto& [ext, warning] : whole) {
    const auto a = import_with_extensions(ext);
    ASSERT_EQ(a.skins.size(), 1u) << warning;
    EXPECT_TRUE(a.skins[0].skeleton.humanoid_bones.empty()) << warning;
    EXPECT_TRUE(has_warning(a, warning)) << warning;
  }
  // An extension that is not an object: tinygltf drops it, so there is no declaration at all.
  const auto not_object = import_with_extensions(json{{"VRMC_vrm", "1.0"}});
  EXPECT_EQ(not_object.skins.at(0).skeleton.humanoid_extension, HumanoidExtension::kNone);
  // Both extensions: VRM 1.0's is read.
  json both = v1({{"hips", {{"node", 1}}}});
  both.update(v0({{{"bone", "hips"}, {"node", 2}}}));
  const auto a = import_with_extensions(both);
  EXPECT_EQ(declared_bones(a), (std::map<std::string, std::string>{{"hips", "J_Bip_C_Hips"}}));
  EXPECT_TRUE(has_warning(a, "both VRMC_vrm and VRM extensions"));
}
