// ImportCache against counted imports: which calls import and which share
// the asset and GLB bytes of an earlier one.
#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/rig_document.h"
#include "server/import_cache.h"

using namespace posecast;

namespace {

struct CountedImport {
  int calls = 0;
  bool fail = false;
  server::ImportCache::Import import() {
    return [this](std::span<const uint8_t> glb) -> tl::expected<anim::GltfAsset, anim::ImportError> {
      ++calls;
      if (fail) return tl::unexpected(anim::ImportError{"refused"});
      return anim::import_gltf_memory(glb, "test.glb");
    };
  }
};

std::vector<uint8_t> rig_glb(uint64_t seed) { return anim::write_glb(anim::make_random_rig(8, seed)); }

}  // namespace

TEST(ImportCache, TheSameBytesOfOneFileShareOneImportWhileItIsHeld) {
  server::ImportCache cache;
  CountedImport counted;
  auto first = cache.get("a.glb", rig_glb(1), counted.import());
  auto second = cache.get("a.glb", rig_glb(1), counted.import());
  ASSERT_TRUE(first && second);
  EXPECT_EQ(counted.calls, 1);
  EXPECT_EQ(first->asset, second->asset);
  EXPECT_EQ(first->glb, second->glb);
  EXPECT_EQ(*first->glb, rig_glb(1));
  EXPECT_EQ(first->asset->skins[0].skeleton.joint_count(), 8u);
  EXPECT_EQ(cache.size(), 1u);
}

TEST(ImportCache, ChangedBytesAnotherFileOrNothingHoldingItImportsAgain) {
  server::ImportCache cache;
  CountedImport counted;
  auto first = cache.get("a.glb", rig_glb(1), counted.import());
  auto changed = cache.get("a.glb", rig_glb(2), counted.import());  // the file was rewritten
  ASSERT_TRUE(first && changed);
  EXPECT_EQ(counted.calls, 2);
  EXPECT_NE(first->asset, changed->asset);
  auto other = cache.get("b.glb", rig_glb(2), counted.import());  // keyed by the file
  ASSERT_TRUE(other);
  EXPECT_EQ(counted.calls, 3);
  EXPECT_NE(other->asset, changed->asset);
  // Once no avatar holds an import, it is gone: the next is made again.
  other = {};
  changed = {};
  first = {};
  EXPECT_EQ(cache.size(), 0u);
  ASSERT_TRUE(cache.get("a.glb", rig_glb(2), counted.import()));
  EXPECT_EQ(counted.calls, 4);
}

TEST(ImportCache, AFailedImportIsReportedAndNotKept) {
  server::ImportCache cache;
  CountedImport counted;
  counted.fail = true;
  auto failed = cache.get("a.glb", rig_glb(1), counted.import());
  ASSERT_FALSE(failed);
  EXPECT_EQ(failed.error().message, "refused");
  EXPECT_EQ(cache.size(), 0u);
  counted.fail = false;
  EXPECT_TRUE(cache.get("a.glb", rig_glb(1), counted.import()));
  EXPECT_EQ(counted.calls, 2);
}

// The start-up scene's imports, entered with put, are what a get of the same
// bytes shares; other bytes are imported.
TEST(ImportCache, AnImportPutInIsSharedByTheSameBytes) {
  server::ImportCache cache;
  CountedImport counted;
  const server::SharedImport scene{std::make_shared<const anim::GltfAsset>(*anim::import_gltf_memory(rig_glb(1), "scene.glb")),
                                   std::make_shared<const std::vector<uint8_t>>(rig_glb(1))};
  cache.put("/assets/a.glb", scene);
  auto same = cache.get("/assets/a.glb", rig_glb(1), counted.import());
  ASSERT_TRUE(same);
  EXPECT_EQ(counted.calls, 0);
  EXPECT_EQ(same->asset, scene.asset);
  EXPECT_EQ(same->glb, scene.glb);
  auto changed = cache.get("/assets/a.glb", rig_glb(2), counted.import());
  ASSERT_TRUE(changed);
  EXPECT_EQ(counted.calls, 1);
  EXPECT_NE(changed->asset, scene.asset);
}
