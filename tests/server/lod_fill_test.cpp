// Level-of-detail fill (PROTOCOL.md §6 "Interpolated frames"), driven tick by
// tick without threads: two copies of one avatar, one with a fill subscriber
// and one without, get the same commands on the same ticks. The exact frames
// must be the same bytes (sampling ahead moves work, not results, also
// across a command that comes between two updates), and every interpolated
// frame must be the closed-form interpolation (GLM, in double) of the exact
// frames around it.
#include <cstring>
#include <optional>
#include <vector>

#include <glm/gtc/matrix_transform.hpp>
#include <glm/gtc/quaternion.hpp>
#include <glm/glm.hpp>
#include <gtest/gtest.h>

#include "proto/wire.h"
#include "server/avatar_sim.h"
#include "server/scene.h"

using namespace posecast;
using namespace posecast::server;

namespace {

constexpr double kPeriod = 1.0 / 60;
constexpr StreamKind kKind = StreamKind::kTrsF32;

struct Frame {
  std::vector<std::byte> bytes;
  proto::PoseHeader header;
  std::vector<anim::Transform> locals;
};

// One avatar and its TRS_F32 stream's subscribers.
struct Played {
  AvatarSim avatar;
  StreamSubscriber subscriber, fill_subscriber;
  Played(const LoadedAvatar& loaded, bool fill) : avatar(0, loaded) {
    subscriber = StreamSubscriber(avatar.enable_stream(kKind));
    if (fill) fill_subscriber = avatar.subscribe_fill(kKind);
  }
  // This tick's frame, if the avatar produced one.
  std::optional<Frame> tick(uint64_t t, TickScratch& scratch) {
    avatar.run_tick(t, kPeriod, kPeriod, scratch);
    const PoseStream::Slot* slot = avatar.stream(kKind).take_latest();
    if (slot == nullptr) return std::nullopt;
    Frame f;
    f.bytes.assign(slot->bytes.get(), slot->bytes.get() + slot->size);
    f.locals.resize(avatar.layout().node_count);
    const auto h = proto::decode_pose(avatar.layout(), std::span(f.bytes).subspan(proto::kHeaderBytes), {f.locals, {}});
    EXPECT_TRUE(h) << "tick " << t;
    if (h) f.header = *h;
    EXPECT_EQ(slot->interpolated, f.header.interpolated());
    return f;
  }
};

AvatarCommand command_for(const AvatarSim& a) {
  AvatarCommand c;
  c.avatar = a.id();
  c.target = &a;
  return c;
}

glm::dquat quat(const anim::Quat& q) { return {q.w, q.x, q.y, q.z}; }
glm::dvec3 vec(const anim::Vec3& v) { return {v.x, v.y, v.z}; }

// The interpolated frame `f` against its exact frames a (before) and b (after).
void expect_between(const Frame& a, const Frame& f, const Frame& b) {
  ASSERT_LT(a.header.tick, f.header.tick);
  ASSERT_LT(f.header.tick, b.header.tick);
  const double u = double(f.header.tick - a.header.tick) / double(b.header.tick - a.header.tick);
  for (std::size_t i = 0; i < f.locals.size(); ++i) {
    glm::dquat qa = quat(a.locals[i].rotation), qb = quat(b.locals[i].rotation);
    if (glm::dot(qa, qb) < 0) qb = -qb;  // the shortest arc
    const glm::dquat q = glm::normalize(qa * (1 - u) + qb * u);
    const glm::dquat got = quat(f.locals[i].rotation);
    EXPECT_NEAR(std::abs(glm::dot(q, got)), 1.0, 1e-6) << "node " << i << " tick " << f.header.tick;
    const glm::dvec3 t = glm::mix(vec(a.locals[i].translation), vec(b.locals[i].translation), u);
    EXPECT_LT(glm::length(t - vec(f.locals[i].translation)), 1e-5) << "node " << i << " tick " << f.header.tick;
    const glm::dvec3 s = glm::mix(vec(a.locals[i].scale), vec(b.locals[i].scale), u);
    EXPECT_LT(glm::length(s - vec(f.locals[i].scale)), 1e-5) << "node " << i << " tick " << f.header.tick;
  }
  // The world transform walks on between them (root motion "apply").
  const glm::dvec3 w = glm::mix(vec(a.header.world.translation), vec(b.header.world.translation), u);
  EXPECT_LT(glm::length(w - vec(f.header.world.translation)), 1e-5) << "tick " << f.header.tick;
  EXPECT_NEAR(f.header.world.yaw, a.header.world.yaw + (b.header.world.yaw - a.header.world.yaw) * u, 1e-5);
}

}  // namespace

TEST(LodFill, ExactFramesUnchangedAndTheTicksBetweenInterpolated) {
  const std::vector<LoadedAvatar> loaded = *load_scene(demo_scene(1));
  Played plain(loaded[0], false), filled(loaded[0], true);
  // One scratch each: on a shared one, plain's update leaves there the very
  // pose that filled's exact frame must take from its pose sampled ahead.
  TickScratch plain_scratch, scratch;
  // Walking across the floor (clip 2, root motion "apply") at every 4th tick.
  for (Played* p : {&plain, &filled}) {
    AvatarCommand c = command_for(p->avatar);
    c.set_layers = true;
    c.layer_count = 1;
    c.layers[0] = {.clip = p->avatar.clip(2), .clip_index = 2};
    c.set_root_motion = true;
    c.root_motion = anim::RootMotionMode::kApply;
    c.set_lod = true;
    c.lod = 4;
    p->avatar.apply(c);
  }
  std::vector<Frame> exact;                // the filled stream's, in order
  std::vector<std::vector<Frame>> between;  // interpolated frames after each exact one
  std::size_t plain_frames = 0;
  constexpr uint64_t kTicks = 120, kSeekTick = 58;
  for (uint64_t t = 1; t <= kTicks; ++t) {
    if (t == kSeekTick) {
      // Between two updates (rate 4): the filled copy has sampled ahead and must
      // rewind, so that the seek shows in this tick's frame as it does without fill.
      for (Played* p : {&plain, &filled}) {
        AvatarCommand c = command_for(p->avatar);
        c.seek = true;
        c.seek_time = 0.25;
        p->avatar.apply(c);
      }
    }
    const std::optional<Frame> p = plain.tick(t, plain_scratch);
    std::optional<Frame> f = filled.tick(t, scratch);
    ASSERT_TRUE(f) << "a fill subscriber gets a frame on every tick, tick " << t;
    if (p) {
      ++plain_frames;
      EXPECT_FALSE(p->header.interpolated());
      EXPECT_FALSE(f->header.interpolated()) << "tick " << t;
      EXPECT_EQ(p->bytes, f->bytes) << "tick " << t << ": an exact frame differs with fill";
      exact.push_back(std::move(*f));
      between.emplace_back();
      continue;
    }
    ASSERT_TRUE(f->header.interpolated()) << "tick " << t;
    ASSERT_FALSE(exact.empty());
    EXPECT_EQ(f->header.sequence, exact.back().header.sequence) << "tick " << t;
    EXPECT_EQ(f->header.clip, exact.back().header.clip);
    EXPECT_EQ(f->header.sample_time, exact.back().header.sample_time);
    EXPECT_TRUE(f->header.root_moved());
    EXPECT_EQ(proto::pose_lod_rate(f->header.flags), 4u);
    between.back().push_back(std::move(*f));
  }
  // Rate 4 over 120 ticks, plus the seek's own frame.
  EXPECT_GE(plain_frames, kTicks / 4);
  EXPECT_LE(plain_frames, kTicks / 4 + 2);
  // Interpolated frames lead to the update planned 4 ticks on: the seek
  // replaced the one after tick 56 by its own at 58, so tick 57's led to a
  // pose never sent, and is not checked.
  std::size_t checked = 0;
  for (std::size_t k = 0; k + 1 < exact.size(); ++k) {
    EXPECT_EQ(exact[k + 1].header.sequence, exact[k].header.sequence + 1);
    EXPECT_LE(between[k].size(), 3u);
    if (exact[k + 1].header.tick - exact[k].header.tick != 4) continue;
    for (const Frame& f : between[k]) expect_between(exact[k], f, exact[k + 1]), ++checked;
  }
  EXPECT_GE(checked, kTicks * 3 / 4 - 8);
  // The seek's frame is exact, on its own tick, at the seek time (its clock
  // then advanced by the ticks since the last update, as without fill).
  bool seen = false;
  for (const Frame& f : exact)
    if (f.header.tick == kSeekTick) {
      seen = true;
      EXPECT_GE(f.header.sample_time, 0.25f);
      EXPECT_LE(f.header.sample_time, 0.25f + 4 * kPeriod);
    }
  EXPECT_TRUE(seen) << "the seek's tick has an exact frame";
}

// Without a fill subscriber nothing is sampled ahead or interpolated, and a
// fill subscriber leaving stops the interpolated frames.
TEST(LodFill, OnlyWhileAFillSubscriberIsThere) {
  const std::vector<LoadedAvatar> loaded = *load_scene(demo_scene(1));
  Played filled(loaded[0], true);
  TickScratch scratch;
  AvatarCommand c = command_for(filled.avatar);
  c.set_lod = true;
  c.lod = 2;
  filled.avatar.apply(c);
  std::size_t frames = 0, interpolated = 0;
  for (uint64_t t = 1; t <= 20; ++t)
    if (auto f = filled.tick(t, scratch)) ++frames, interpolated += f->header.interpolated();
  EXPECT_GE(frames, 19u);
  EXPECT_GE(interpolated, 8u);
  filled.fill_subscriber.reset();
  frames = interpolated = 0;
  for (uint64_t t = 21; t <= 40; ++t)
    if (auto f = filled.tick(t, scratch)) ++frames, interpolated += f->header.interpolated();
  EXPECT_EQ(interpolated, 0u);
  EXPECT_EQ(frames, 10u);  // every 2nd tick
}

// A palette stream's fill frames: model space and the palette of the
// interpolated locals (the TRS_F32 stream's fill frame of the same tick),
// composed here with GLM: parent x T x R x S, then x the inverse bind.
TEST(LodFill, PaletteFillFramesAreThePaletteOfTheInterpolatedLocals) {
  const std::vector<LoadedAvatar> loaded = *load_scene(demo_scene(1));
  Played played(loaded[0], true);
  AvatarSim& a = played.avatar;
  PoseStream& palette_stream = a.enable_stream(StreamKind::kMat43Palette);
  StreamSubscriber sub(palette_stream), fill = a.subscribe_fill(StreamKind::kMat43Palette);
  TickScratch scratch;
  AvatarCommand c = command_for(a);
  c.set_lod = true;
  c.lod = 4;
  a.apply(c);
  const anim::Skeleton& sk = a.skeleton();
  std::vector<anim::Mat34> palette(sk.joint_count());
  std::size_t compared = 0;
  for (uint64_t t = 1; t <= 12; ++t) {
    const std::optional<Frame> trs = played.tick(t, scratch);
    ASSERT_TRUE(trs);
    const PoseStream::Slot* slot = palette_stream.take_latest();
    ASSERT_NE(slot, nullptr);
    const std::span<const std::byte> body(slot->bytes.get() + proto::kHeaderBytes, slot->size - proto::kHeaderBytes);
    const auto h = proto::decode_pose(a.layout(), body, {{}, palette});
    ASSERT_TRUE(h);
    EXPECT_EQ(h->interpolated(), trs->header.interpolated());
    if (!h->interpolated()) continue;
    std::vector<glm::dmat4> models(sk.node_count());
    for (std::size_t n = 0; n < sk.node_count(); ++n) {
      const anim::Transform& l = trs->locals[n];
      const glm::dmat4 local = glm::translate(glm::dmat4(1), vec(l.translation)) * glm::mat4_cast(quat(l.rotation)) *
                               glm::scale(glm::dmat4(1), vec(l.scale));
      models[n] = sk.parents[n] < 0 ? local : models[std::size_t(sk.parents[n])] * local;
    }
    for (std::size_t j = 0; j < sk.joint_count(); ++j) {
      glm::dmat4 inverse_bind(1);
      for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 4; ++col) inverse_bind[col][r] = sk.inverse_binds[j](r, col);
      const glm::dmat4 want = models[std::size_t(sk.joint_nodes[j])] * inverse_bind;
      for (int r = 0; r < 3; ++r)
        for (int col = 0; col < 4; ++col) EXPECT_NEAR(palette[j](r, col), want[col][r], 1e-4) << "joint " << j << " tick " << t;
    }
    ++compared;
  }
  EXPECT_EQ(compared, 8u);  // updates at 1 (the command), 4, 8 and 12 (phase 0); the 8 ticks between
}
