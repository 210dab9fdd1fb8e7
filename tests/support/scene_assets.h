#pragma once
// Live scene changes in tests (PROTOCOL.md §4 add_avatar, remove_avatar,
// reload): a fresh --assets folder named after the running test and removed
// with it, holding demo.glb (the humanoid) and rig.glb (a 12-joint random
// rig, no humanoid bones), and the requests that edit a scene.
#include <unistd.h>

#include <cstdint>
#include <filesystem>
#include <fstream>
#include <optional>
#include <span>
#include <string>
#include <vector>

#include <gtest/gtest.h>

#include "anim/rig_document.h"
#include "proto/control.h"

namespace posecast::test {

inline void write_file(const std::filesystem::path& p, std::span<const uint8_t> bytes) {
  std::ofstream f(p, std::ios::binary | std::ios::trunc);
  f.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

struct SceneAssets {
  std::filesystem::path dir;
  std::vector<uint8_t> demo = anim::write_glb(anim::make_demo_humanoid());
  std::vector<uint8_t> rig = anim::write_glb(anim::make_random_rig(12, 3));
  SceneAssets() {
    dir = std::filesystem::temp_directory_path() / ("posecast-assets-" + std::to_string(::getpid()) + "-" +
                                                    ::testing::UnitTest::GetInstance()->current_test_info()->name());
    std::filesystem::remove_all(dir);
    std::filesystem::create_directories(dir);
    write_file(dir / "demo.glb", demo);
    write_file(dir / "rig.glb", rig);
  }
  ~SceneAssets() { std::filesystem::remove_all(dir); }
  SceneAssets(const SceneAssets&) = delete;
  SceneAssets& operator=(const SceneAssets&) = delete;
};

// add_avatar (of `file` under --assets; without one, the built-in demo),
// remove_avatar or reload of `name`.
inline proto::ControlRequest scene_edit(proto::RequestType t, std::string name, std::optional<std::string> file = std::nullopt) {
  proto::ControlRequest r;
  r.type = t;
  r.name = std::move(name);
  if (t == proto::RequestType::kAddAvatar && !file) r.builtin = "demo";
  r.file = std::move(file);
  return r;
}

}  // namespace posecast::test
