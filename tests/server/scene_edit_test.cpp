// Live scene changes (PROTOCOL.md §4 add_avatar, remove_avatar, reload) on an
// in-process server on 127.0.0.1 port 0. The references are independent of
// the server: joint counts come from importing the same files here, frames
// are told apart by the avatar id in their header, and late ticks come from
// the server's own clock (stats). Every wait is bounded.
#include <chrono>
#include <filesystem>
#include <map>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/rig_document.h"
#include "client/connection.h"
#include "proto/pose_frame.h"
#include "proto/skeleton_message.h"
#include "tests/support/http_exchange.h"
#include "tests/support/scene_assets.h"
#include "tests/support/test_server.h"

using namespace posecast;
using namespace std::chrono_literals;
namespace fs = std::filesystem;

namespace {

std::size_t joints_of(std::span<const uint8_t> glb) {
  return anim::import_gltf_memory(glb, "ref.glb")->skins[0].skeleton.joint_count();
}

using Assets = test::SceneAssets;
using test::scene_edit;
using test::write_file;

test::TestServer server_with(const Assets& a, int hz = 60) {
  return test::TestServer(2, hz, [&](server::ServerOptions& o) { o.assets = a.dir; });
}

std::unique_ptr<client::Connection> connect(uint16_t port) {
  auto c = std::make_unique<client::Connection>();
  EXPECT_TRUE(c->connect("127.0.0.1", port, 2000ms));
  EXPECT_TRUE(c->handshake("scene-edit-test", 2000ms));
  return c;
}

// The reply of type `type`, or the server's error code as the error.
tl::expected<nlohmann::json, std::string> ask(client::Connection& c, const proto::ControlRequest& r, std::string_view type) {
  if (!c.send_request(r)) return tl::unexpected(std::string("send"));
  auto reply = c.await_reply(type, 5000ms, [](const client::Message&) {});
  if (!reply) return tl::unexpected(reply.error().server_code.empty() ? reply.error().message : reply.error().server_code);
  return *reply;
}

proto::ControlRequest subscribe(std::string name) {
  proto::ControlRequest r;
  r.type = proto::RequestType::kSubscribe;
  r.avatars = {false, {std::move(name)}};
  return r;
}

std::optional<proto::SkeletonMessage> skeleton_of(const client::Message& m) {
  proto::SkeletonMessage sk;
  if (m.type != proto::MessageType::kSkeleton || !proto::decode(m.body, sk)) return std::nullopt;
  return sk;
}

std::optional<uint32_t> pose_avatar(const client::Message& m) {
  if (m.type != proto::MessageType::kPose) return std::nullopt;
  auto h = proto::decode_pose_header(m.body);
  return h ? std::optional(h->avatar_id) : std::nullopt;
}

bool is_event(const client::Message& m, std::string_view event) {
  if (m.type != proto::MessageType::kControl) return false;
  auto j = proto::parse_reply(proto::control_text(m.body));
  return j && (*j)["type"] == "event" && (*j).value("event", "") == event;
}

uint64_t late_ticks(client::Connection& c) {
  proto::ControlRequest r;
  r.type = proto::RequestType::kStats;
  return ask(c, r, "stats").value()["late_ticks"].get<uint64_t>();
}

}  // namespace

TEST(SceneEdit, AddedAvatarGetsTheNextIdAndStreamsFramesOfItsFile) {
  Assets assets;
  auto s = server_with(assets);
  auto c = connect(s.port);
  auto added = ask(*c, scene_edit(proto::RequestType::kAddAvatar, "extra", "rig.glb"), "added");
  ASSERT_TRUE(added) << added.error();
  EXPECT_EQ((*added)["avatar"], 2);  // after demo-0 and demo-1
  EXPECT_EQ((*added)["joints"], joints_of(assets.rig));
  ASSERT_TRUE(ask(*c, subscribe("extra"), "subscribed"));
  std::optional<proto::SkeletonMessage> sk;
  int frames = 0;
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  while (frames < 10 && std::chrono::steady_clock::now() < deadline) {
    auto m = c->read(1000ms);
    ASSERT_TRUE(m);
    if (auto k = skeleton_of(*m)) sk = k;
    if (auto id = pose_avatar(*m)) {
      ASSERT_TRUE(sk) << "a frame before its SKELETON";
      EXPECT_EQ(*id, 2u);
      ++frames;
    }
  }
  EXPECT_EQ(frames, 10);
  ASSERT_TRUE(sk);
  EXPECT_EQ(sk->avatar_name, "extra");
  EXPECT_EQ(sk->joints.size(), joints_of(assets.rig));
  // `*` now includes it; `list` shows it.
  proto::ControlRequest list;
  list.type = proto::RequestType::kList;
  auto l = ask(*c, list, "avatars");
  ASSERT_TRUE(l);
  EXPECT_EQ((*l)["total"], 3);
  EXPECT_EQ((*l)["avatars"][2]["lod"], "auto");  // the defaults
  EXPECT_EQ((*l)["avatars"][2]["priority"], 0);
  // A level of detail and a priority of its own, as a scene file gives them.
  proto::ControlRequest ranked = scene_edit(proto::RequestType::kAddAvatar, "ranked", "rig.glb");
  ranked.lod = 2;
  ranked.priority = 7;
  ASSERT_TRUE(ask(*c, ranked, "added"));
  l = ask(*c, list, "avatars");
  ASSERT_TRUE(l);
  EXPECT_EQ((*l)["avatars"][3]["lod"], 2);
  EXPECT_EQ((*l)["avatars"][3]["update_rate"], 2);
  EXPECT_EQ((*l)["avatars"][3]["priority"], 7);
}

TEST(SceneEdit, RemovedAvatarsSubscriberGetsTheEventAndNoFrameAfterIt) {
  Assets assets;
  auto s = server_with(assets);
  auto admin = connect(s.port), watcher = connect(s.port);
  ASSERT_TRUE(ask(*admin, scene_edit(proto::RequestType::kAddAvatar, "gone", "demo.glb"), "added"));
  ASSERT_TRUE(ask(*watcher, subscribe("gone"), "subscribed"));
  int before = 0;
  while (before < 5) {
    auto m = watcher->read(2000ms);
    ASSERT_TRUE(m);
    if (pose_avatar(*m) == 2u) ++before;
  }
  auto removed = ask(*admin, scene_edit(proto::RequestType::kRemoveAvatar, "gone"), "removed");
  ASSERT_TRUE(removed) << removed.error();
  EXPECT_EQ((*removed)["avatar"], 2);
  bool event = false;
  int after = 0;
  const auto until = std::chrono::steady_clock::now() + 2s;
  while (std::chrono::steady_clock::now() < until) {
    auto m = watcher->read(300ms);
    if (!m) break;  // a quiet stream: nothing more arrives
    if (is_event(*m, "avatar_removed")) event = true;
    else if (event && pose_avatar(*m) == 2u) ++after;
  }
  EXPECT_TRUE(event);
  EXPECT_EQ(after, 0);
  proto::ControlRequest list;
  list.type = proto::RequestType::kList;
  auto l = ask(*admin, list, "avatars");
  ASSERT_TRUE(l);
  EXPECT_EQ((*l)["total"], 2);
  for (const auto& a : (*l)["avatars"]) EXPECT_NE(a["name"], "gone");
  EXPECT_EQ(ask(*admin, scene_edit(proto::RequestType::kRemoveAvatar, "gone"), "removed").error(), "unknown_avatar");
  // Its id is not reused.
  auto again = ask(*admin, scene_edit(proto::RequestType::kAddAvatar, "gone", "demo.glb"), "added");
  ASSERT_TRUE(again);
  EXPECT_EQ((*again)["avatar"], 3);
}

TEST(SceneEdit, ReloadSwapsToTheChangedFileAndABrokenFileKeepsTheOldOne) {
  Assets assets;
  auto s = server_with(assets);
  auto c = connect(s.port);
  ASSERT_TRUE(ask(*c, scene_edit(proto::RequestType::kAddAvatar, "r", "rig.glb"), "added"));
  ASSERT_TRUE(ask(*c, subscribe("r"), "subscribed"));
  write_file(assets.dir / "rig.glb", assets.demo);  // the file changes: another skeleton
  auto reloaded = ask(*c, scene_edit(proto::RequestType::kReload, "r"), "reloaded");
  ASSERT_TRUE(reloaded) << reloaded.error();
  EXPECT_EQ((*reloaded)["joints"], joints_of(assets.demo));
  // Its subscriber: avatar_reloaded, then the new SKELETON, then frames of the new layout.
  bool event = false;
  std::optional<proto::SkeletonMessage> sk;
  int frames = 0;
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  while (frames < 5 && std::chrono::steady_clock::now() < deadline) {
    auto m = c->read(1000ms);
    ASSERT_TRUE(m);
    if (is_event(*m, "avatar_reloaded")) event = true;
    if (auto k = skeleton_of(*m); k && event) sk = k;
    if (pose_avatar(*m) == 2u && sk) ++frames;
  }
  ASSERT_TRUE(sk);
  EXPECT_EQ(sk->joints.size(), joints_of(assets.demo));
  EXPECT_EQ(frames, 5);
  // A broken file: the error, and the avatar goes on playing the last good one.
  const std::vector<uint8_t> junk{'n', 'o', 't', ' ', 'g', 'l', 'b'};
  write_file(assets.dir / "rig.glb", junk);
  EXPECT_EQ(ask(*c, scene_edit(proto::RequestType::kReload, "r"), "reloaded").error(), "import_failed");
  int still = 0;
  while (still < 5) {
    auto m = c->read(2000ms);
    ASSERT_TRUE(m);
    ASSERT_FALSE(skeleton_of(*m)) << "no new SKELETON after a failed reload";
    if (pose_avatar(*m) == 2u) ++still;
  }
}

// Adds of one file share its import (ImportCache) only while its bytes stay
// the same: after the file changes, a new add plays the new skeleton and an
// earlier add keeps the one it was made from.
TEST(SceneEdit, AddsOfOneFileFollowItsBytes) {
  Assets assets;
  auto s = server_with(assets);
  auto c = connect(s.port);
  for (const char* name : {"a", "b"}) {
    auto added = ask(*c, scene_edit(proto::RequestType::kAddAvatar, name, "rig.glb"), "added");
    ASSERT_TRUE(added) << added.error();
    EXPECT_EQ((*added)["joints"], joints_of(assets.rig));
  }
  write_file(assets.dir / "rig.glb", assets.demo);
  auto changed = ask(*c, scene_edit(proto::RequestType::kAddAvatar, "c", "rig.glb"), "added");
  ASSERT_TRUE(changed) << changed.error();
  EXPECT_EQ((*changed)["joints"], joints_of(assets.demo));
  // Each SKELETON is its own avatar's: b the rig it was added from, c the new file.
  proto::ControlRequest both = subscribe("b");
  both.avatars.names.push_back("c");  // one request: ask() would drop the first SKELETON while awaiting a second reply
  ASSERT_TRUE(ask(*c, both, "subscribed"));
  std::map<std::string, std::size_t> joints;
  const auto deadline = std::chrono::steady_clock::now() + 3s;
  while (joints.size() < 2 && std::chrono::steady_clock::now() < deadline) {
    auto m = c->read(1000ms);
    ASSERT_TRUE(m);
    if (auto k = skeleton_of(*m)) joints[k->avatar_name] = k->joints.size();
  }
  EXPECT_EQ(joints["b"], joints_of(assets.rig));
  EXPECT_EQ(joints["c"], joints_of(assets.demo));
}

// GET /avatars/NAME.glb serves what plays: an added avatar's file, a reloaded
// avatar's new file, nothing for a removed one (start-up avatars included).
TEST(SceneEdit, AvatarFilesOverHttpFollowAddReloadAndRemove) {
  Assets assets;
  test::TestServer s(2, 60, [&](server::ServerOptions& o) {
    o.assets = assets.dir;
    o.http_port = 0;
  });
  auto glb_of = [&](const std::string& name) { return test::http_get(s.http_port, "/avatars/" + name + ".glb"); };
  auto bytes = [](const std::vector<uint8_t>& b) { return std::string(b.begin(), b.end()); };
  auto c = connect(s.port);
  EXPECT_EQ(test::status_line(glb_of("extra")), "HTTP/1.1 404 Not Found");
  ASSERT_TRUE(ask(*c, scene_edit(proto::RequestType::kAddAvatar, "extra", "rig.glb"), "added"));
  auto got = glb_of("extra");
  ASSERT_EQ(test::status_line(got), "HTTP/1.1 200 OK");
  EXPECT_EQ(test::body_of(got), bytes(assets.rig));

  write_file(assets.dir / "rig.glb", assets.demo);
  ASSERT_TRUE(ask(*c, scene_edit(proto::RequestType::kReload, "extra"), "reloaded"));
  EXPECT_EQ(test::body_of(glb_of("extra")), bytes(assets.demo));

  ASSERT_TRUE(ask(*c, scene_edit(proto::RequestType::kRemoveAvatar, "extra"), "removed"));
  EXPECT_EQ(test::status_line(glb_of("extra")), "HTTP/1.1 404 Not Found");
  ASSERT_EQ(test::status_line(glb_of("demo-0")), "HTTP/1.1 200 OK");
  ASSERT_TRUE(ask(*c, scene_edit(proto::RequestType::kRemoveAvatar, "demo-0"), "removed"));
  EXPECT_EQ(test::status_line(glb_of("demo-0")), "HTTP/1.1 404 Not Found");
}

// A start-up avatar's file is served as it was loaded, also after the file
// on disk changed: a client that samples the download checks what plays.
// (It was read again on the first download, so it served the new file.)
TEST(SceneEdit, AStartupAvatarsFileIsServedAsLoaded) {
  Assets assets;
  test::TestServer s(
      2, 60,
      [&](server::ServerOptions& o) {
        o.assets = assets.dir;
        o.http_port = 0;
      },
      [&](std::vector<server::AvatarSpec>& specs) { specs[0].file = (assets.dir / "rig.glb").string(); });
  write_file(assets.dir / "rig.glb", assets.demo);
  const auto got = test::http_get(s.http_port, "/avatars/demo-0.glb");
  ASSERT_EQ(test::status_line(got), "HTTP/1.1 200 OK");
  const std::string body = test::body_of(got);
  EXPECT_EQ(body.size(), assets.rig.size());
  EXPECT_TRUE(body == std::string(assets.rig.begin(), assets.rig.end())) << "not the bytes the avatar was loaded from";
}

// A scene file's path and an add_avatar's path relative to --assets name
// one file alike (import_key), also through a linked folder, so that an add
// of a scene's file finds the scene's import in the ImportCache.
TEST(SceneEdit, AStartupPathAndARequestPathOfOneFileHaveOneImportKey) {
  Assets assets;
  const fs::path link = assets.dir.string() + "-link";
  fs::remove(link);
  fs::create_directory_symlink(assets.dir, link);
  server::AvatarSpec scene_avatar, requested;
  scene_avatar.file = (link / "rig.glb").string();
  requested.file = "rig.glb";
  const auto read = server::read_asset(fs::canonical(assets.dir), requested.file);
  ASSERT_TRUE(read) << read.error().message;
  EXPECT_EQ(server::import_key(scene_avatar), server::import_key(requested, read->path));
  EXPECT_EQ(server::import_key(scene_avatar), fs::canonical(assets.dir / "rig.glb").string());
  fs::remove(link);
}

TEST(SceneEdit, PathsOutsideTheAssetsFolderAndBadRequestsAreNamedErrors) {
  Assets assets;
  fs::create_symlink("/etc/passwd", assets.dir / "out.glb");
  fs::create_directories(assets.dir / "sub");
  fs::create_directory_symlink("/etc", assets.dir / "sub" / "etc");
  auto s = server_with(assets);
  auto c = connect(s.port);
  auto add = [&](std::string file) { return ask(*c, scene_edit(proto::RequestType::kAddAvatar, "x", std::move(file)), "added"); };
  EXPECT_EQ(add("../demo.glb").error(), "outside_assets");
  EXPECT_EQ(add("sub/../../demo.glb").error(), "outside_assets");
  EXPECT_EQ(add((assets.dir / "demo.glb").string()).error(), "outside_assets");
  EXPECT_EQ(add("/etc/passwd").error(), "outside_assets");
  EXPECT_EQ(add("out.glb").error(), "outside_assets");
  EXPECT_EQ(add("sub/etc/passwd").error(), "outside_assets");
  EXPECT_EQ(add("missing.glb").error(), "import_failed");
  EXPECT_EQ(add("sub").error(), "import_failed");  // a folder
  ASSERT_TRUE(add("demo.glb"));
  EXPECT_EQ(add("demo.glb").error(), "avatar_exists");
  EXPECT_EQ(ask(*c, scene_edit(proto::RequestType::kAddAvatar, "demo-0", "demo.glb"), "added").error(), "avatar_exists");
  EXPECT_EQ(ask(*c, scene_edit(proto::RequestType::kReload, "nobody"), "reloaded").error(), "unknown_avatar");
  auto b = ask(*c, scene_edit(proto::RequestType::kAddAvatar, "b"), "added");  // the built-in demo
  ASSERT_TRUE(b) << b.error();
  EXPECT_EQ((*b)["joints"], joints_of(assets.demo));
}

// Under TSan (./dev): the tick loads the list while the I/O thread swaps and frees.
TEST(SceneEdit, AddRemoveLoopWithSubscribersMissesNoTick) {
  Assets assets;
  auto s = server_with(assets, 30);
  auto admin = connect(s.port), watcher = connect(s.port);
  proto::ControlRequest all;
  all.type = proto::RequestType::kSubscribe;
  ASSERT_TRUE(ask(*watcher, all, "subscribed"));
  const uint64_t late_before = late_ticks(*admin);
  constexpr int kCycles = 20;
  for (int i = 0; i < kCycles; ++i) {
    const std::string name = "loop-" + std::to_string(i);
    auto added = ask(*admin, scene_edit(proto::RequestType::kAddAvatar, name, "demo.glb"), "added");
    ASSERT_TRUE(added) << added.error();
    ASSERT_TRUE(ask(*watcher, subscribe(name), "subscribed"));
    ASSERT_TRUE(ask(*admin, scene_edit(proto::RequestType::kRemoveAvatar, name), "removed"));
  }
  std::this_thread::sleep_for(100ms);  // a few ticks over the last list
  EXPECT_EQ(late_ticks(*admin), late_before);
  proto::ControlRequest list;
  list.type = proto::RequestType::kList;
  auto l = ask(*admin, list, "avatars");
  ASSERT_TRUE(l);
  EXPECT_EQ((*l)["total"], 2);
}
