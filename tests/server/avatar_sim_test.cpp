// AvatarSim's matrix frames: model space and the palette live in the tick's
// scratch (TickScratch), computed during the avatar's own encode and only
// for the matrix streams that take the frame. Two avatars of different rigs
// run one after another on one scratch, as a tick worker runs them; each
// model-space and palette frame must be its own TRS_F32 frame of the same
// tick composed with GLM in double (parent x T x R x S, then x the inverse
// bind), whichever of the two streams it has and whatever ran before it.
// A live (VMC) avatar keeps its own pose between received poses, beside
// played avatars that write theirs into the same scratch.
#include <algorithm>
#include <chrono>
#include <cmath>
#include <memory>
#include <vector>

#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/glm.hpp>
#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/rig_document.h"
#include "proto/wire.h"
#include "server/avatar_sim.h"
#include "server/live_pose.h"
#include "server/scene.h"
#include "vmc/bone_map.h"

using namespace posecast;
using namespace posecast::server;

namespace {

constexpr double kPeriod = 1.0 / 60;

glm::dmat4 local_matrix(const anim::Transform& l) {
  return glm::translate(glm::dmat4(1), glm::dvec3(l.translation.x, l.translation.y, l.translation.z)) *
         glm::mat4_cast(glm::dquat(l.rotation.w, l.rotation.x, l.rotation.y, l.rotation.z)) *
         glm::scale(glm::dmat4(1), glm::dvec3(l.scale.x, l.scale.y, l.scale.z));
}

// One avatar with a TRS_F32 subscriber and subscribers of `matrix_kinds`,
// each also a fill subscriber when `fill` (PROTOCOL.md §6 "Interpolated frames").
struct Subscribed {
  AvatarSim avatar;
  std::vector<StreamKind> matrix_kinds;
  std::vector<StreamSubscriber> subscribers;
  int interpolated = 0;  // TRS_F32 frames taken that were interpolated
  Subscribed(uint32_t id, const LoadedAvatar& loaded, std::vector<StreamKind> kinds, bool fill = false)
      : avatar(id, loaded), matrix_kinds(std::move(kinds)) {
    subscribe(StreamKind::kTrsF32, fill);
    for (const StreamKind k : matrix_kinds) subscribe(k, fill);
  }
  void subscribe(StreamKind k, bool fill) {
    subscribers.emplace_back(avatar.enable_stream(k));
    if (fill) subscribers.push_back(avatar.subscribe_fill(k));
  }
  AvatarCommand command() const {
    AvatarCommand c;
    c.avatar = avatar.id();
    c.target = &avatar;
    return c;
  }
  // This tick's frame of stream k decoded into `locals` or `matrices`.
  proto::PoseHeader take(StreamKind k, std::vector<anim::Transform>& locals, std::vector<anim::Mat34>& matrices) {
    const PoseStream::Slot* slot = avatar.stream(k).take_latest();
    EXPECT_NE(slot, nullptr);
    if (slot == nullptr) return {};
    if (k == StreamKind::kTrsF32) interpolated += slot->interpolated;
    locals.resize(avatar.layout().node_count);
    matrices.resize(avatar.layout().joint_count);
    const std::span<const std::byte> body(slot->bytes.get() + proto::kHeaderBytes, slot->size - proto::kHeaderBytes);
    const auto h = proto::decode_pose(avatar.layout(), body, {locals, matrices});
    EXPECT_TRUE(h);
    return h.value_or(proto::PoseHeader{});
  }
  // This tick's matrix frames against its TRS_F32 frame; returns the frames
  // compared. `locals_out`: the TRS_F32 frame's pose.
  int check(uint64_t tick, std::vector<anim::Transform>* locals_out = nullptr) {
    std::vector<anim::Transform> locals, unused_locals;
    std::vector<anim::Mat34> unused, matrices;
    const proto::PoseHeader trs = take(StreamKind::kTrsF32, locals, unused);
    EXPECT_EQ(trs.tick, tick);
    const anim::Skeleton& sk = avatar.skeleton();
    std::vector<glm::dmat4> models(sk.node_count());
    for (std::size_t n = 0; n < sk.node_count(); ++n)
      models[n] = sk.parents[n] < 0 ? local_matrix(locals[n]) : models[std::size_t(sk.parents[n])] * local_matrix(locals[n]);
    int compared = 0;
    for (const StreamKind k : matrix_kinds) {
      const proto::PoseHeader h = take(k, unused_locals, matrices);
      EXPECT_EQ(h.tick, tick);
      EXPECT_EQ(h.sequence, trs.sequence);
      for (std::size_t j = 0; j < sk.joint_count(); ++j) {
        glm::dmat4 want = models[std::size_t(sk.joint_nodes[j])];
        if (k == StreamKind::kMat43Palette) {
          glm::dmat4 inverse_bind(1);
          for (int r = 0; r < 3; ++r)
            for (int c = 0; c < 4; ++c) inverse_bind[c][r] = sk.inverse_binds[j](r, c);
          want = want * inverse_bind;
        }
        for (int r = 0; r < 3; ++r)
          for (int c = 0; c < 4; ++c)
            EXPECT_NEAR(matrices[j](r, c), want[c][r], 1e-4)
                << "avatar " << avatar.id() << " kind " << int(k) << " joint " << j << " tick " << tick;
      }
      ++compared;
    }
    if (locals_out != nullptr) *locals_out = locals;
    return compared;
  }
};

LoadedAvatar loaded_rig(const anim::RigDocument& doc) {
  LoadedAvatar la;
  la.spec.name = "rig";
  la.source = "rig.glb";
  la.asset = std::make_shared<const anim::GltfAsset>(*anim::import_gltf_memory(anim::write_glb(doc), "rig.glb"));
  return la;
}

}  // namespace

TEST(AvatarSim, MatrixFramesOfAvatarsSharingOneScratchAreEachTheirOwn) {
  const std::vector<LoadedAvatar> demo = *load_scene(demo_scene(1));
  const LoadedAvatar rig = loaded_rig(anim::make_random_rig(40, 7));
  // The larger rig first, so the demo avatar after it would read the rig's
  // matrices if it took any it had not computed itself; a palette stream
  // without a model-space one needs model space all the same.
  Subscribed big(0, rig, {StreamKind::kMat43Model, StreamKind::kMat43Palette});
  Subscribed small(1, demo[0], {StreamKind::kMat43Palette});
  Subscribed model_only(2, rig, {StreamKind::kMat43Model});
  ASSERT_GT(big.avatar.skeleton().node_count(), small.avatar.skeleton().node_count());
  TickScratch scratch;
  int compared = 0;
  for (uint64_t t = 1; t <= 6; ++t) {
    for (Subscribed* s : {&big, &small, &model_only}) s->avatar.run_tick(t, kPeriod, kPeriod, scratch);
    for (Subscribed* s : {&big, &small, &model_only}) compared += s->check(t);
  }
  EXPECT_EQ(compared, 6 * 4);
}

TEST(AvatarSim, ALiveAvatarKeepsItsPoseBetweenReceivedPoses) {
  const std::vector<LoadedAvatar> demo = *load_scene(demo_scene(1));
  const LoadedAvatar rig = loaded_rig(anim::make_random_rig(40, 7));
  Subscribed live(0, demo[0], {StreamKind::kMat43Model, StreamKind::kMat43Palette});
  Subscribed played(1, rig, {StreamKind::kMat43Palette});
  LivePoseSource source(*vmc::build_vmc_rig(live.avatar.skeleton()));
  live.avatar.set_live_source(&source);
  // One bone turned 40 degrees about x, sent once before the first tick.
  const vmc::VmcRig& vrig = source.rig();
  std::size_t turned = 1;
  while (turned < vrig.bones.size() && vrig.bones[turned].chain.size() != 1) ++turned;
  ASSERT_LT(turned, vrig.bones.size());
  const float half = 0.5f * 40 * anim::kPi / 180;
  const anim::Quat sent{std::sin(half), 0, 0, std::cos(half)};
  LivePose& p = source.back();
  p.bones[turned].rotation = sent;
  p.received[turned] = 1;
  p.received_ns = std::chrono::duration_cast<std::chrono::nanoseconds>(
                      std::chrono::steady_clock::now().time_since_epoch()).count();
  source.publish();
  TickScratch scratch;
  std::vector<anim::Transform> first, later;
  for (uint64_t t = 1; t <= 4; ++t) {
    live.avatar.run_tick(t, kPeriod, kPeriod, scratch);
    played.avatar.run_tick(t, kPeriod, kPeriod, scratch);  // writes its pose where a played avatar's goes
    EXPECT_EQ(played.check(t), 1);
    EXPECT_EQ(live.check(t, t == 1 ? &first : &later), 2);
    if (t == 1) continue;
    ASSERT_EQ(later.size(), first.size());
    for (std::size_t n = 0; n < first.size(); ++n) {
      EXPECT_EQ(later[n].rotation.x, first[n].rotation.x) << "node " << n << " tick " << t;
      EXPECT_EQ(later[n].translation.y, first[n].translation.y) << "node " << n << " tick " << t;
    }
  }
  const anim::Quat got = first[std::size_t(vrig.bones[turned].node)].rotation;
  EXPECT_NEAR(std::fabs(got.x * sent.x + got.y * sent.y + got.z * sent.z + got.w * sent.w), 1.0, 1e-6);
}

// A degraded avatar with fill subscribers (lod 4): its exact frames come from
// the pose it sampled ahead, the ticks between are blended into the scratch,
// and a command between updates rewinds it; every model-space and palette
// frame must be its own TRS_F32 frame's.
TEST(AvatarSim, AFillAvatarsMatrixFramesAreThoseOfItsOwnPose) {
  const std::vector<LoadedAvatar> demo = *load_scene(demo_scene(1));
  const LoadedAvatar rig = loaded_rig(anim::make_random_rig(40, 7));
  Subscribed big(0, rig, {StreamKind::kMat43Model, StreamKind::kMat43Palette});
  Subscribed filled(1, demo[0], {StreamKind::kMat43Model, StreamKind::kMat43Palette}, true);
  AvatarCommand lod = filled.command();
  lod.set_lod = true;
  lod.lod = 4;
  filled.avatar.apply(lod);
  TickScratch scratch;
  int compared = 0;
  for (uint64_t t = 1; t <= 16; ++t) {
    if (t == 7) {
      AvatarCommand seek = filled.command();
      seek.seek = true;
      seek.seek_time = 0.25;
      filled.avatar.apply(seek);
    }
    big.avatar.run_tick(t, kPeriod, kPeriod, scratch);
    filled.avatar.run_tick(t, kPeriod, kPeriod, scratch);
    compared += big.check(t) + filled.check(t);
  }
  EXPECT_EQ(compared, 16 * 4);
  EXPECT_GE(filled.interpolated, 8);
}

// Instances of one skin share one layout (AvatarSim's `like`), and their
// frames are the bytes an avatar with a layout of its own encodes; another
// skin keeps its own.
TEST(AvatarSim, InstancesOfOneSkinShareOneLayout) {
  const std::vector<LoadedAvatar> demo = *load_scene(demo_scene(1));
  const LoadedAvatar rig = loaded_rig(anim::make_random_rig(40, 7));
  AvatarSim first(0, demo[0]);
  AvatarSim shared(1, demo[0], &first);
  AvatarSim own(2, demo[0]);
  AvatarSim other(3, rig, &first);
  EXPECT_EQ(&shared.layout(), &first.layout());
  EXPECT_NE(&own.layout(), &first.layout());
  EXPECT_NE(&other.layout(), &first.layout());
  EXPECT_EQ(other.layout().node_count, other.skeleton().node_count());
  TickScratch scratch;
  for (AvatarSim* a : {&shared, &own}) a->enable_stream(StreamKind::kTrsQ).subscribers = 1;
  for (uint64_t t = 1; t <= 4; ++t) {
    shared.run_tick(t, kPeriod, kPeriod, scratch);
    own.run_tick(t, kPeriod, kPeriod, scratch);
    const PoseStream::Slot* a = shared.stream(StreamKind::kTrsQ).take_latest();
    const PoseStream::Slot* b = own.stream(StreamKind::kTrsQ).take_latest();
    ASSERT_TRUE(a != nullptr && b != nullptr) << t;
    // The same payload bytes after headers that differ in the avatar id only.
    ASSERT_EQ(a->size, b->size) << t;
    const std::span<const std::byte> body_a = std::span(a->bytes.get(), a->size).subspan(proto::kHeaderBytes);
    const std::span<const std::byte> body_b = std::span(b->bytes.get(), b->size).subspan(proto::kHeaderBytes);
    const auto header_a = proto::decode_pose_header(body_a), header_b = proto::decode_pose_header(body_b);
    ASSERT_TRUE(header_a && header_b) << t;
    EXPECT_EQ(header_a->avatar_id, 1u);
    EXPECT_EQ(header_b->avatar_id, 2u);
    EXPECT_EQ(header_a->tick, header_b->tick);
    EXPECT_EQ(header_a->sequence, header_b->sequence);
    EXPECT_TRUE(std::equal(body_a.begin() + proto::kPoseHeaderBytes, body_a.end(), body_b.begin() + proto::kPoseHeaderBytes,
                           body_b.end()))
        << t;
  }
}

