// server/shared_data: an installed binary finds <prefix>/share/posecast beside
// its bin/; anything else falls back to the source tree.
#include <fstream>

#include <gtest/gtest.h>

#include "server/shared_data.h"

namespace fs = std::filesystem;
using posecast::server::shared_data_dir;
using posecast::server::shared_data_dir_for;

TEST(SharedData, InstalledBinaryFindsShareBesideItsBin) {
  const fs::path prefix = fs::path(::testing::TempDir()) / "shared_data_test_prefix";
  fs::remove_all(prefix);
  fs::create_directories(prefix / "bin");
  std::ofstream(prefix / "bin" / "posecast-server") << "";
  const fs::path source = "/nonexistent/source";
  EXPECT_EQ(shared_data_dir_for(prefix / "bin" / "posecast-server", source), source) << "no share/posecast yet";
  fs::create_directories(prefix / "share" / "posecast");
  EXPECT_EQ(shared_data_dir_for(prefix / "bin" / "posecast-server", source), prefix / "share" / "posecast");
  // A file where the directory should be is not a data directory.
  fs::remove_all(prefix / "share" / "posecast");
  std::ofstream(prefix / "share" / "posecast") << "";
  EXPECT_EQ(shared_data_dir_for(prefix / "bin" / "posecast-server", source), source);
  fs::remove_all(prefix);
}

TEST(SharedData, BuildTreeBinaryUsesTheSourceTree) {
  // This test runs from the build tree, which has no share/posecast.
  EXPECT_EQ(shared_data_dir(), fs::path(POSECAST_SOURCE_DIR));
  EXPECT_TRUE(fs::exists(shared_data_dir() / "scenes" / "example.json"));
}
