// Bad files get a clear error naming the file and the element, never a crash:
// each case breaks one thing in an otherwise valid fixture.
#include <sys/stat.h>
#include <unistd.h>

#include <cmath>
#include <cstring>
#include <filesystem>
#include <fstream>
#include <functional>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/limits.h"
#include "anim/rig_document.h"
#include "tests/support/gltf_fixture.h"

using namespace posecast::anim;
using posecast::test::GltfFixture;
using posecast::test::minimal_skinned_fixture;

namespace {

std::string import_error(const GltfFixture& f) {
  auto r = import_gltf_memory(f.bytes(), "bad.gltf");
  return r ? std::string("(imported fine)") : r.error().message;
}

std::string import_error_bytes(const std::string& s) {
  const std::vector<uint8_t> b(s.begin(), s.end());
  auto r = import_gltf_memory(b, "bad.bin");
  return r ? std::string("(imported fine)") : r.error().message;
}

// The accessor index of animation 0 sampler `s`'s input or output.
int sampler_accessor(const GltfFixture& f, int s, const char* which) {
  return f.doc["animations"][0]["samplers"][s][which].get<int>();
}

void put_float(GltfFixture& f, int accessor, int element, float v) {
  const auto& bv = f.doc["bufferViews"][f.doc["accessors"][accessor]["bufferView"].get<int>()];
  std::memcpy(f.bin.data() + bv["byteOffset"].get<std::size_t>() + 4 * element, &v, 4);
}

struct Case {
  const char* name;
  std::function<void(GltfFixture&)> mutate;
  const char* expect;  // substring of the message
};

}  // namespace

TEST(GltfErrors, FixtureItselfImports) {
  EXPECT_EQ(import_error(minimal_skinned_fixture()), "(imported fine)");
}

TEST(GltfErrors, MissingFileAndNotGltf) {
  auto missing = import_gltf_file("/nonexistent/dir/avatar.glb");
  ASSERT_FALSE(missing);
  EXPECT_NE(missing.error().message.find("/nonexistent/dir/avatar.glb: no such file"), std::string::npos);
  EXPECT_NE(import_error_bytes("hello, I am not a model").find("bad.bin: not a glTF file"), std::string::npos);
  EXPECT_NE(import_error_bytes("{\"asset\": 3").find("bad.bin: not a valid glTF"), std::string::npos);
  std::string glb("glTF\x02\0\0\0\x10\0\0\0garbage-after-header", 32);
  EXPECT_NE(import_error_bytes(glb).find("bad.bin"), std::string::npos);
  EXPECT_NE(import_error_bytes(glb), "(imported fine)");
  EXPECT_NE(import_error_bytes(std::string("glTF", 4)), "(imported fine)");
}

TEST(GltfErrors, EachBrokenElementIsNamed) {
  const Case cases[] = {
      {"no skin", [](GltfFixture& f) { f.doc.erase("skins"); }, "has no skin"},
      {"skin joint out of range", [](GltfFixture& f) { f.doc["skins"][0]["joints"][1] = 99; },
       "skin 0: joint 1 refers to node 99"},
      {"duplicate joint", [](GltfFixture& f) { f.doc["skins"][0]["joints"][1] = 1; }, "listed twice"},
      {"ibm accessor out of range", [](GltfFixture& f) { f.doc["skins"][0]["inverseBindMatrices"] = 42; },
       "accessor index 42 out of range"},
      {"node child out of range", [](GltfFixture& f) { f.doc["nodes"][2]["children"] = {7}; },
       "node 2: child index 7 out of range"},
      {"cycle", [](GltfFixture& f) { f.doc["nodes"][2]["children"] = {0}; }, "cycle"},
      {"two parents", [](GltfFixture& f) { f.doc["nodes"][0]["children"] = {1, 2}; }, "two parents"},
      {"no common root",
       [](GltfFixture& f) {
         f.doc["nodes"].push_back({{"name", "stray"}});
         f.doc["scenes"][0]["nodes"].push_back(3);
         f.doc["skins"][0]["joints"] = {1, 3};
         f.doc["skins"][0].erase("inverseBindMatrices");
       },
       "no common root"},
      {"skeleton not an ancestor", [](GltfFixture& f) { f.doc["skins"][0]["skeleton"] = 2; }, "not an ancestor"},
      {"ibm count", [](GltfFixture& f) { f.doc["accessors"][0]["count"] = 1; }, "inverseBindMatrices has 1 matrices for 2 joints"},
      {"ibm wrong type", [](GltfFixture& f) { f.doc["accessors"][0]["type"] = "VEC4"; f.doc["accessors"][0]["count"] = 8; },
       "skin 0 inverseBindMatrices: accessor 0: type 4"},
      {"accessor past bufferView",
       [](GltfFixture& f) { f.doc["accessors"][sampler_accessor(f, 0, "output")]["count"] = 5; }, "needs 80 bytes of bufferView"},
      {"bufferView past buffer", [](GltfFixture& f) { f.doc["bufferViews"][1]["byteLength"] = 100000; }, "exceed buffer 0"},
      {"bad bufferView index", [](GltfFixture& f) { f.doc["accessors"][sampler_accessor(f, 1, "input")]["bufferView"] = 40; },
       "bufferView 40 out of range"},
      {"stride smaller than element", [](GltfFixture& f) { f.doc["bufferViews"][2]["byteStride"] = 4; },
       "byteStride 4 is smaller"},
      {"output count does not match input",
       [](GltfFixture& f) { f.doc["animations"][0]["samplers"][1]["output"] = sampler_accessor(f, 0, "input"); },
       "channel 1"},
      {"cubic output count",
       [](GltfFixture& f) { f.doc["animations"][0]["samplers"][1]["interpolation"] = "CUBICSPLINE"; },
       "output has 2 elements for 2 keys (6 expected for CUBICSPLINE)"},
      {"times not increasing", [](GltfFixture& f) { put_float(f, sampler_accessor(f, 1, "input"), 1, 0.0f); },
       "key times not strictly increasing at key 1"},
      {"NaN key time", [](GltfFixture& f) { put_float(f, sampler_accessor(f, 0, "input"), 1, NAN); },
       "element 1 holds a NaN"},
      {"infinite translation", [](GltfFixture& f) { put_float(f, sampler_accessor(f, 1, "output"), 4, INFINITY); },
       "element 1 holds a NaN or infinite value"},
      {"NaN inverse bind", [](GltfFixture& f) { put_float(f, 0, 5, NAN); }, "skin 0 inverseBindMatrices: accessor 0: element 0"},
      {"unsupported component type",
       [](GltfFixture& f) { f.doc["accessors"][sampler_accessor(f, 1, "input")]["componentType"] = 5123; },
       "unsupported component type UNSIGNED_SHORT"},
      {"sparse accessor",
       [](GltfFixture& f) {
         f.doc["accessors"][sampler_accessor(f, 1, "output")]["sparse"] = {
             {"count", 1}, {"indices", {{"bufferView", 1}, {"componentType", 5125}}}, {"values", {{"bufferView", 1}}}};
       },
       "sparse accessors are not supported"},
      {"channel node out of range", [](GltfFixture& f) { f.doc["animations"][0]["channels"][0]["target"]["node"] = 12; },
       "target node 12 out of range"},
      {"channel sampler out of range", [](GltfFixture& f) { f.doc["animations"][0]["channels"][0]["sampler"] = 5; },
       "sampler index 5 out of range"},
      {"duplicate channel target",
       [](GltfFixture& f) { f.doc["animations"][0]["channels"][1]["target"] = {{"node", 1}, {"path", "rotation"}}; },
       "already animated"},
      {"unknown interpolation", [](GltfFixture& f) { f.doc["animations"][0]["samplers"][0]["interpolation"] = "SMOOTH"; },
       "unknown interpolation \"SMOOTH\""},
      {"zero quaternion key", [](GltfFixture& f) { for (int i = 4; i < 8; ++i) put_float(f, sampler_accessor(f, 0, "output"), i, 0); },
       "rotation key 1 is a zero quaternion"},
      {"node matrix size", [](GltfFixture& f) { f.doc["nodes"][1]["matrix"] = {1, 0}; },
       "node 1 \"j0\": matrix has 2 elements"},
  };
  for (const Case& c : cases) {
    GltfFixture f = minimal_skinned_fixture();
    c.mutate(f);
    const std::string msg = import_error(f);
    EXPECT_NE(msg.find("bad.gltf"), std::string::npos) << c.name << ": " << msg;
    EXPECT_NE(msg.find(c.expect), std::string::npos) << c.name << ": " << msg;
  }
}

TEST(GltfErrors, MorphWeightChannelIsSkippedWithWarning) {
  GltfFixture f = minimal_skinned_fixture();
  f.doc["animations"][0]["channels"].push_back({{"sampler", 1}, {"target", {{"node", 2}, {"path", "weights"}}}});
  auto r = import_gltf_memory(f.bytes(), "morph.gltf");
  ASSERT_TRUE(r) << r.error().message;
  ASSERT_EQ(r->warnings.size(), 1u);
  EXPECT_NE(r->warnings[0].find("morph-weight channel skipped"), std::string::npos);
}

TEST(GltfErrors, TruncatedAndBitFlippedFilesNeverCrash) {
  // Every prefix and a sweep of single-byte corruptions of a valid file: each
  // either imports or returns an error; sanitizer builds catch bad reads.
  const std::string good = minimal_skinned_fixture().to_string();
  for (std::size_t n = 0; n < good.size(); n += 7) (void)import_error_bytes(good.substr(0, n));
  for (std::size_t i = 0; i < good.size(); i += 5) {
    std::string bad = good;
    bad[i] = char(bad[i] ^ 0x15);
    (void)import_error_bytes(bad);
  }
  SUCCEED();
}

namespace {

namespace fs = std::filesystem;

void write_file(const fs::path& p, const std::vector<uint8_t>& bytes) {
  std::ofstream out(p, std::ios::binary);
  out.write(reinterpret_cast<const char*>(bytes.data()), std::streamsize(bytes.size()));
}

// A fresh <tmp>/<name>/ holding models/ (the asset's folder) and, outside it,
// secret.bin with exactly the fixture's buffer bytes, so a .gltf that reaches
// it would import fine if nothing stopped it.
struct ExternalBufferFolder {
  fs::path root, models;
  GltfFixture fixture = minimal_skinned_fixture();

  explicit ExternalBufferFolder(const std::string& name) : root(fs::path(::testing::TempDir()) / name), models(root / "models") {
    fs::remove_all(root);
    fs::create_directories(models);
    write_file(root / "secret.bin", fixture.bin);
  }
  ~ExternalBufferFolder() { fs::remove_all(root); }

  // Writes models/avatar.gltf whose buffer 0 has `uri`; returns the import result's message.
  std::string import_with_uri(const std::string& uri) const {
    nlohmann::json doc = fixture.doc;
    doc["buffers"] = {{{"byteLength", fixture.bin.size()}, {"uri", uri}}};
    const std::string text = doc.dump();
    write_file(models / "avatar.gltf", {text.begin(), text.end()});
    auto r = import_gltf_file((models / "avatar.gltf").string());
    return r ? std::string("(imported fine)") : r.error().message;
  }
};

void expect_refused(const std::string& msg, const std::string& uri_shown, const std::string& why) {
  EXPECT_NE(msg.find("avatar.gltf"), std::string::npos) << msg;
  EXPECT_NE(msg.find("uri \"" + uri_shown + "\" refused"), std::string::npos) << msg;
  EXPECT_NE(msg.find(why), std::string::npos) << msg;
}

}  // namespace

// Issue 9 item 7: external URIs resolve only inside the .gltf's own folder.
TEST(GltfExternalUri, SiblingFilesStillLoad) {
  ExternalBufferFolder f("uri_siblings");
  write_file(f.models / "avatar.bin", f.fixture.bin);
  EXPECT_EQ(f.import_with_uri("avatar.bin"), "(imported fine)");
  fs::create_directories(f.models / "sub dir");
  write_file(f.models / "sub dir" / "a b.bin", f.fixture.bin);
  EXPECT_EQ(f.import_with_uri("sub%20dir/a%20b.bin"), "(imported fine)");  // percent-encoded, RFC 3986
  EXPECT_EQ(f.import_with_uri("./sub%20dir/a%20b.bin"), "(imported fine)");
  fs::create_symlink("avatar.bin", f.models / "inside-link.bin");  // a symlink that stays inside
  EXPECT_EQ(f.import_with_uri("inside-link.bin"), "(imported fine)");
}

TEST(GltfExternalUri, EscapesAreRefusedWithTheUriNamed) {
  ExternalBufferFolder f("uri_escapes");
  expect_refused(f.import_with_uri("../secret.bin"), "../secret.bin", "\"..\"");
  expect_refused(f.import_with_uri("sub/../../secret.bin"), "sub/../../secret.bin", "\"..\"");
  expect_refused(f.import_with_uri("%2e%2e/secret.bin"), "../secret.bin", "\"..\"");  // decoded before the check
  expect_refused(f.import_with_uri("%2E%2E%2Fsecret.bin"), "../secret.bin", "\"..\"");
  const std::string absolute = (f.root / "secret.bin").string();
  expect_refused(f.import_with_uri(absolute), absolute, "absolute path");
  expect_refused(f.import_with_uri("file://" + absolute), "file://" + absolute, "scheme");
  expect_refused(f.import_with_uri("data:application/json,{}"), "data:application/json,{}", "data: URI tinygltf does not decode");
  fs::create_symlink("../secret.bin", f.models / "link.bin");
  expect_refused(f.import_with_uri("link.bin"), "link.bin", "outside the asset's folder");
  fs::create_directory_symlink("..", f.models / "up");
  expect_refused(f.import_with_uri("up/secret.bin"), "up/secret.bin", "outside the asset's folder");
}

TEST(GltfExternalUri, WorkingDirectoryIsNotSearched) {
  // tinygltf falls back to the working directory for a URI it cannot find
  // next to the file; that is outside the asset's folder as well.
  ExternalBufferFolder f("uri_cwd");
  const std::string name = "posecast_uri_cwd_secret.bin";
  write_file(fs::current_path() / name, f.fixture.bin);
  const std::string msg = f.import_with_uri(name);
  fs::remove(fs::current_path() / name);
  EXPECT_NE(msg, "(imported fine)");
  EXPECT_NE(msg.find(name), std::string::npos) << msg;
}

TEST(GltfExternalUri, SpecialAndOversizedBufferFilesAreRefusedUnread) {
  ExternalBufferFolder f("uri_special");
  ASSERT_EQ(mkfifo((f.models / "fifo.bin").c_str(), 0600), 0);  // would block a reader forever
  expect_refused(f.import_with_uri("fifo.bin"), "fifo.bin", "not a regular file (FIFO)");
  fs::create_directory(f.models / "dir.bin");
  expect_refused(f.import_with_uri("dir.bin"), "dir.bin", "is a directory");
  // A sparse file one byte over the budget: refused from its size, never read.
  const fs::path huge = f.models / "huge.bin";
  write_file(huge, {});
  fs::resize_file(huge, kMaxExternalBytes + 1);
  expect_refused(f.import_with_uri("huge.bin"), "huge.bin", "268435457 bytes, limit 256 MiB");
}

// Issue 9 item 6: the .gltf/.glb itself is stat'ed before it is opened.
TEST(GltfFileRead, NonRegularAndOversizedFilesAreNamed) {
  ExternalBufferFolder f("file_special");
  const fs::path fifo = f.models / "fifo.glb";
  ASSERT_EQ(mkfifo(fifo.c_str(), 0600), 0);
  const auto message = [](const fs::path& p) {
    auto r = import_gltf_file(p.string());
    return r ? std::string("(imported fine)") : r.error().message;
  };
  EXPECT_EQ(message(fifo), fifo.string() + ": not a regular file (FIFO)");
  EXPECT_EQ(message(f.models), f.models.string() + ": is a directory");
  EXPECT_EQ(message("/dev/zero"), "/dev/zero: not a regular file (character device)");
  const fs::path huge = f.models / "huge.glb";
  write_file(huge, {});
  fs::resize_file(huge, kMaxGltfFileBytes + 1);
  EXPECT_EQ(message(huge), huge.string() + ": 268435457 bytes, limit 256 MiB");
}

// A .gltf as GLB (what the server serves and its imports parse): every
// external buffer goes into the one BIN chunk, not into the JSON as base64
// (4/3 of its bytes, slow to write and parse), each view moved by where its
// buffer landed; the GLB imports as the .gltf does. Two buffers, the second
// with 1 MiB that no view uses and the animation's views 8 bytes into it.
TEST(GltfAsGlb, ExternalBuffersGoIntoTheBinChunk) {
  ExternalBufferFolder f("as_glb");
  nlohmann::json doc = f.fixture.doc;
  std::vector<uint8_t> second(8, 0xAB);
  second.insert(second.end(), f.fixture.bin.begin(), f.fixture.bin.end());
  second.resize(second.size() + (1u << 20));
  doc["buffers"] = {{{"byteLength", f.fixture.bin.size()}, {"uri", "a.bin"}}, {{"byteLength", second.size()}, {"uri", "b.bin"}}};
  for (std::size_t v = 1; v < doc["bufferViews"].size(); ++v) {  // view 0, the inverse binds, stays in a.bin
    doc["bufferViews"][v]["buffer"] = 1;
    doc["bufferViews"][v]["byteOffset"] = doc["bufferViews"][v].value("byteOffset", 0) + 8;
  }
  write_file(f.models / "a.bin", f.fixture.bin);
  write_file(f.models / "b.bin", second);
  const std::string text = doc.dump();
  write_file(f.models / "avatar.gltf", {text.begin(), text.end()});
  const std::string path = (f.models / "avatar.gltf").string();

  auto glb = read_as_glb(path);
  ASSERT_TRUE(glb) << glb.error().message;
  ASSERT_GE(glb->size(), 12u);
  EXPECT_EQ(std::memcmp(glb->data(), "glTF", 4), 0);
  EXPECT_LT(glb->size(), f.fixture.bin.size() + second.size() + 8192) << "buffers written as base64";
  auto from_glb = import_gltf_memory(*glb, "avatar.glb");
  auto from_gltf = import_gltf_file(path);
  ASSERT_TRUE(from_glb) << from_glb.error().message;
  ASSERT_TRUE(from_gltf) << from_gltf.error().message;
  const SkinAsset &a = from_glb->skins.at(0), &b = from_gltf->skins.at(0);
  ASSERT_EQ(a.skeleton.joint_count(), 2u);
  EXPECT_EQ(a.skeleton.joint_count(), b.skeleton.joint_count());
  for (std::size_t j = 0; j < 2; ++j)
    EXPECT_EQ(std::memcmp(&a.skeleton.inverse_binds[j], &b.skeleton.inverse_binds[j], sizeof(Mat34)), 0) << j;
  ASSERT_EQ(a.clips.size(), 1u);
  EXPECT_EQ(a.clips[0].duration, 2.0f);  // the fixture's translation keys {0, 2}
  EXPECT_EQ(a.clips[0].times, b.clips[0].times);
  ASSERT_EQ(a.clips[0].vec_values.size(), b.clips[0].vec_values.size());
  EXPECT_EQ(std::memcmp(a.clips[0].vec_values.data(), b.clips[0].vec_values.data(), a.clips[0].vec_values.size() * sizeof(Vec3)), 0);
  ASSERT_EQ(a.clips[0].quat_keys.size(), b.clips[0].quat_keys.size());
  EXPECT_EQ(std::memcmp(a.clips[0].quat_keys.data(), b.clips[0].quat_keys.data(), a.clips[0].quat_keys.size() * sizeof(QuatKey)), 0);
}

namespace {

// A GLB of `doc` with `bin` as its BIN chunk (buffer 0, no uri), by hand.
std::vector<uint8_t> glb_of(const nlohmann::json& doc, std::vector<uint8_t> bin) {
  std::string json = doc.dump();
  json.resize((json.size() + 3) & ~std::size_t(3), ' ');
  bin.resize((bin.size() + 3) & ~std::size_t(3), 0);
  std::vector<uint8_t> out;
  auto u32 = [&out](uint32_t v) {
    for (int i = 0; i < 4; ++i) out.push_back(uint8_t(v >> (8 * i)));
  };
  out.insert(out.end(), {'g', 'l', 'T', 'F'});
  u32(2);
  u32(uint32_t(12 + 8 + json.size() + 8 + bin.size()));
  u32(uint32_t(json.size()));
  out.insert(out.end(), {'J', 'S', 'O', 'N'});
  out.insert(out.end(), json.begin(), json.end());
  u32(uint32_t(bin.size()));
  out.insert(out.end(), {'B', 'I', 'N', '\0'});
  out.insert(out.end(), bin.begin(), bin.end());
  return out;
}

}  // namespace

// A GLB that carries all its buffers is served as it is, byte for byte; one
// that refers to an external buffer is packed like a .gltf, so that the
// bytes the server compares and parses hold that buffer too.
TEST(GltfAsGlb, AGlbIsKeptUnlessItRefersToExternalBuffers) {
  const std::vector<uint8_t> demo = write_glb(make_demo_humanoid());
  auto kept = memory_as_glb(demo, "demo.glb", ".");
  ASSERT_TRUE(kept) << kept.error().message;
  EXPECT_TRUE(*kept == demo);

  ExternalBufferFolder f("glb_external");
  nlohmann::json doc = f.fixture.doc;
  doc["buffers"] = {{{"byteLength", f.fixture.bin.size()}}, {{"byteLength", f.fixture.bin.size()}, {"uri", "b.bin"}}};
  for (std::size_t v = 1; v < doc["bufferViews"].size(); ++v) doc["bufferViews"][v]["buffer"] = 1;
  write_file(f.models / "b.bin", f.fixture.bin);
  const std::vector<uint8_t> glb = glb_of(doc, f.fixture.bin);
  auto packed = memory_as_glb(glb, "avatar.glb", f.models.string());
  ASSERT_TRUE(packed) << packed.error().message;
  EXPECT_FALSE(*packed == glb);
  auto from_packed = import_gltf_memory(*packed, "packed.glb", (f.root / "elsewhere").string());  // needs no folder
  ASSERT_TRUE(from_packed) << from_packed.error().message;
  EXPECT_EQ(from_packed->skins.at(0).clips.at(0).duration, 2.0f);
  write_file(f.models / "b.bin", std::vector<uint8_t>(f.fixture.bin.size(), 0));  // the external buffer changes: so do the bytes
  auto changed = memory_as_glb(glb, "avatar.glb", f.models.string());
  ASSERT_TRUE(changed) << changed.error().message;
  EXPECT_FALSE(*changed == *packed);
}

// Each view is checked against its own buffer before the buffers become
// one, where a view past the end of its buffer would read the next one's
// bytes, or a byteOffset near 2^64 would wrap round into another's.
TEST(GltfAsGlb, AViewPastItsOwnBufferIsRefusedBeforeTheMerge) {
  ExternalBufferFolder f("as_glb_views");
  std::vector<uint8_t> second(64, 0xCD);
  write_file(f.models / "a.bin", f.fixture.bin);
  write_file(f.models / "b.bin", second);
  auto as_glb = [&](int view, int buffer, uint64_t offset) {
    nlohmann::json doc = f.fixture.doc;
    doc["buffers"] = {{{"byteLength", f.fixture.bin.size()}, {"uri", "a.bin"}}, {{"byteLength", second.size()}, {"uri", "b.bin"}}};
    doc["bufferViews"][view]["buffer"] = buffer;
    doc["bufferViews"][view]["byteOffset"] = offset;
    const std::string text = doc.dump();
    write_file(f.models / "avatar.gltf", {text.begin(), text.end()});
    auto r = read_as_glb((f.models / "avatar.gltf").string());
    return r ? std::string("(packed fine)") : r.error().message;
  };
  const std::size_t last = f.fixture.doc["bufferViews"].size() - 1;
  const uint64_t length = f.fixture.doc["bufferViews"][last]["byteLength"];
  EXPECT_EQ(as_glb(int(last), 0, f.fixture.bin.size() - length), "(packed fine)");
  const std::string past = as_glb(int(last), 0, f.fixture.bin.size() - length + 4);
  EXPECT_NE(past.find("bufferView " + std::to_string(last) + ": byteOffset"), std::string::npos) << past;
  EXPECT_NE(past.find("exceed buffer 0 (" + std::to_string(f.fixture.bin.size()) + " bytes)"), std::string::npos) << past;
  const std::string wrapped = as_glb(int(last), 1, ~uint64_t(0) - f.fixture.bin.size() + 8);
  EXPECT_NE(wrapped.find("exceed buffer 1 (64 bytes)"), std::string::npos) << wrapped;
}
