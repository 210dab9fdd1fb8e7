// POSE frames: round trips in every encoding and space within each encoding's
// stated error, the TRS_Q size target, and hostile input (truncation at every
// byte, wrong counts, types, reserved bits, NaN, trailing bytes).
#include <cmath>
#include <random>

#include <gtest/gtest.h>

#include "anim/gltf_import.h"
#include "anim/pose.h"
#include "anim/rig_document.h"
#include "proto/describe.h"
#include "proto/framing.h"
#include "proto/pose_frame.h"

using namespace posecast;
using namespace posecast::proto;

namespace {

struct Avatar {
  anim::GltfAsset asset;
  SkeletonMessage skeleton;
  PoseLayout layout;
  explicit Avatar(const anim::RigDocument& doc) {
    asset = *anim::import_gltf_memory(anim::write_glb(doc), "t.glb");
    skeleton = describe_avatar(asset.skins[0], asset.clip_names, 7, "a", "t.glb");
    layout = PoseLayout::from(skeleton);
  }
  const anim::SkinAsset& skin() const { return asset.skins[0]; }
};

const Avatar& demo() {
  static const Avatar a(anim::make_demo_humanoid());
  return a;
}

std::vector<std::byte> encode(const PoseLayout& layout, const PoseHeader& h, const PoseInput& in) {
  std::vector<std::byte> buf(max_pose_bytes(layout, h.encoding));
  auto n = encode_pose(layout, h, in, buf);
  EXPECT_TRUE(n) << (n ? "" : to_string(n.error()));
  buf.resize(n ? *n : 0);
  return buf;
}

std::span<const std::byte> body_of(const std::vector<std::byte>& msg) {
  auto s = split_message(msg);
  EXPECT_TRUE(s);
  return s ? s->body : std::span<const std::byte>{};
}

}  // namespace

TEST(PoseFrame, RoundTripEveryEncodingAndSpace) {
  for (uint64_t seed : {1, 2, 3}) {
    const Avatar av(anim::make_random_rig(40, seed));
    const anim::Skeleton& sk = av.skin().skeleton;
    anim::SkeletonPose pose(sk);
    std::vector<anim::Mat34> model_joints(sk.joint_count());
    for (float t : {0.0f, 0.37f, 1.3f}) {
      ASSERT_TRUE(anim::update_pose(sk, av.skin().clips[0], t, pose));
      for (std::size_t j = 0; j < sk.joint_count(); ++j) model_joints[j] = pose.models[sk.joint_nodes[j]];
      const struct { Encoding e; Space s; } combos[] = {{Encoding::kMat43F32, Space::kLocal}, {Encoding::kMat43F32, Space::kModel},
                                                      {Encoding::kMat43F32, Space::kPalette}, {Encoding::kTrsF32, Space::kLocal},
                                                      {Encoding::kTrsQ, Space::kLocal}};
      for (const auto& c : combos) {
        PoseHeader h{.avatar_id = 7, .sequence = 0xFFFFFFFFu, .tick = 1ull << 40, .clip = 0, .encoding = c.e, .space = c.s,
                     .sample_time = t, .flags = uint16_t(t > 1 ? kPoseFlagBlended : 0)};
        const PoseInput in{pose.locals, c.s == Space::kModel ? std::span<const anim::Mat34>(model_joints)
                                                             : std::span<const anim::Mat34>(pose.palette)};
        const auto msg = encode(av.layout, h, in);
        std::vector<anim::Transform> locals(sk.node_count());
        std::vector<anim::Mat34> mats(sk.node_count());
        auto d = decode_pose(av.layout, body_of(msg), {locals, mats});
        ASSERT_TRUE(d) << to_string(d.error());
        EXPECT_EQ(d->avatar_id, 7u);
        EXPECT_EQ(d->sequence, 0xFFFFFFFFu);
        EXPECT_EQ(d->tick, 1ull << 40);
        EXPECT_EQ(d->sample_time, t);
        EXPECT_EQ(d->count, av.layout.entry_count(c.s));
        EXPECT_EQ(d->flags, h.flags);
        const float rot_eps_rad = c.e == Encoding::kTrsQ ? 0.009f * anim::kPi / 180 : 1e-6f;
        const anim::Vec3 range = av.layout.quantization.translation_max - av.layout.quantization.translation_min;
        for (std::size_t i = 0; i < d->count; ++i) {
          if (c.e == Encoding::kMat43F32) {
            const anim::Mat34 expect = c.s == Space::kLocal ? anim::matrix_from_transform(pose.locals[i])
                                       : c.s == Space::kModel ? model_joints[i] : pose.palette[i];
            for (int k = 0; k < 12; ++k) EXPECT_EQ(mats[i].m[k], expect.m[k]);
            continue;
          }
          EXPECT_LE(anim::angle_between(locals[i].rotation, pose.locals[i].rotation), rot_eps_rad + 1e-6f);
          EXPECT_GE(locals[i].rotation.w, 0.0f);
          const float tx = c.e == Encoding::kTrsQ ? range.x / 65535 / 2 * 1.01f + 1e-7f : 0;
          EXPECT_NEAR(locals[i].translation.x, pose.locals[i].translation.x, tx);
          EXPECT_NEAR(locals[i].translation.y, pose.locals[i].translation.y, c.e == Encoding::kTrsQ ? range.y / 65535 / 2 * 1.01f + 1e-7f : 0);
          EXPECT_NEAR(locals[i].translation.z, pose.locals[i].translation.z, c.e == Encoding::kTrsQ ? range.z / 65535 / 2 * 1.01f + 1e-7f : 0);
          const float s_eps = c.e == Encoding::kTrsQ ? std::fabs(pose.locals[i].scale.x) / 2048 + 1e-7f : 0;
          EXPECT_NEAR(locals[i].scale.x, pose.locals[i].scale.x, s_eps);
        }
      }
    }
  }
}

TEST(PoseFrame, TrsQIsAtMostTwelveBytesPerJointForTheWalkingHumanoid) {
  const Avatar& av = demo();
  const anim::Skeleton& sk = av.skin().skeleton;
  anim::SkeletonPose pose(sk);
  for (float t = 0; t < 1.0f; t += 0.05f) {
    anim::update_pose(sk, av.skin().clips[0], t, pose);
    const auto msg = encode(av.layout, {.encoding = Encoding::kTrsQ, .space = Space::kLocal}, {pose.locals, {}});
    const std::size_t payload = msg.size() - kHeaderBytes - kPoseHeaderBytes;
    EXPECT_LE(double(payload) / sk.joint_count(), 12.0) << payload;
  }
}

TEST(PoseFrameValidation, TruncationAtEveryByteOffset) {
  const Avatar& av = demo();
  anim::SkeletonPose pose(av.skin().skeleton);
  anim::update_pose(av.skin().skeleton, av.skin().clips[0], 0.4f, pose);
  std::vector<anim::Transform> locals(pose.locals.size());
  std::vector<anim::Mat34> mats(pose.locals.size());
  for (Encoding e : {Encoding::kMat43F32, Encoding::kTrsF32, Encoding::kTrsQ}) {
    const auto msg = encode(av.layout, {.encoding = e, .space = Space::kLocal}, {pose.locals, pose.palette});
    const auto body = body_of(msg);
    for (std::size_t n = 0; n < body.size(); ++n)
      EXPECT_FALSE(decode_pose(av.layout, body.first(n), {locals, mats})) << to_string(e) << " at " << n;
    for (std::size_t n = 0; n < msg.size(); ++n) EXPECT_FALSE(split_message(std::span(msg).first(n)));
    // One trailing byte is rejected too.
    std::vector<std::byte> longer(body.begin(), body.end());
    longer.push_back(std::byte{0});
    EXPECT_EQ(decode_pose(av.layout, longer, {locals, mats}).error(), ProtoError::kTrailingBytes);
  }
}

TEST(PoseFrameValidation, HostileFields) {
  const Avatar& av = demo();
  anim::SkeletonPose pose(av.skin().skeleton);
  anim::update_pose(av.skin().skeleton, av.skin().clips[0], 0.4f, pose);
  std::vector<anim::Transform> locals(pose.locals.size());
  std::vector<anim::Mat34> mats(pose.locals.size());
  const auto msg = encode(av.layout, {.encoding = Encoding::kTrsF32, .space = Space::kLocal}, {pose.locals, {}});
  const auto good = body_of(msg);
  auto mutate = [&](std::size_t offset, std::vector<uint8_t> bytes) {
    std::vector<std::byte> b(good.begin(), good.end());
    for (std::size_t i = 0; i < bytes.size(); ++i) b[offset + i] = std::byte(bytes[i]);
    return decode_pose(av.layout, b, {locals, mats});
  };
  EXPECT_EQ(mutate(18, {9}).error(), ProtoError::kUnknownType);           // encoding id
  EXPECT_EQ(mutate(18, {4}).error(), ProtoError::kUnsupportedEncoding);   // reserved delta id
  EXPECT_EQ(mutate(19, {7}).error(), ProtoError::kUnknownType);           // space id
  EXPECT_EQ(mutate(19, {1}).error(), ProtoError::kUnsupportedEncoding);   // TRS in model space
  EXPECT_EQ(mutate(20, {0, 0, 0xC0, 0x7F}).error(), ProtoError::kNonFinite);  // NaN sample time
  EXPECT_EQ(mutate(24, {3, 0}).error(), ProtoError::kBadCount);           // count != nodes
  EXPECT_EQ(mutate(24, {0xFF, 0xFF}).error(), ProtoError::kBadCount);
  // Flags (§6): bit 0 (blended), bit 1 (root moved, with its block: below)
  // bits 2-3 (lod 0..2, rates 1, 2, 4) and bit 4 (interpolated) are known;
  // lod 3 and bits 5-15 are reserved.
  const auto blended = mutate(26, {1, 0});
  ASSERT_TRUE(blended);
  EXPECT_EQ(blended->flags, kPoseFlagBlended);
  for (const auto& [flags, rate] : {std::pair{0x00u, 1u}, {0x04u, 2u}, {0x08u, 4u}, {0x09u, 4u}}) {
    const auto lod = mutate(26, {uint8_t(flags), 0});
    ASSERT_TRUE(lod) << flags;
    EXPECT_EQ(pose_lod_rate(lod->flags), rate) << flags;
  }
  EXPECT_EQ(mutate(26, {0x0C, 0}).error(), ProtoError::kBadReserved);  // lod 3
  const auto interpolated = mutate(26, {0x18, 0});
  ASSERT_TRUE(interpolated);
  EXPECT_TRUE(interpolated->interpolated());
  EXPECT_EQ(pose_lod_rate(interpolated->flags), 4u);
  EXPECT_EQ(mutate(26, {0x20, 0}).error(), ProtoError::kBadReserved);
  EXPECT_EQ(mutate(26, {0, 0x80}).error(), ProtoError::kBadReserved);
  EXPECT_EQ(mutate(16, {0xFF, 0x7F}).error(), ProtoError::kOutOfRange);   // clip index
  EXPECT_EQ(mutate(kPoseHeaderBytes, {0, 0, 0x80, 0x7F}).error(), ProtoError::kNonFinite);  // +inf translation
  EXPECT_EQ(mutate(kPoseHeaderBytes + 12, {0, 0, 0, 0x40}).error(), ProtoError::kOutOfRange);  // |q| != 1
  // Output spans smaller than the frame: refused, not overrun.
  std::vector<anim::Transform> small(3);
  EXPECT_EQ(decode_pose(av.layout, good, {small, {}}).error(), ProtoError::kBadCount);
}

TEST(PoseFrameValidation, TrsQHalfFloatInfinityRejected) {
  const Avatar av(anim::make_random_rig(8, 4));
  std::vector<anim::Transform> in(av.layout.node_count);
  in[0].scale = {1e9f, 1, 1};  // becomes +inf as a half float
  const auto msg = encode(av.layout, {.encoding = Encoding::kTrsQ, .space = Space::kLocal}, {in, {}});
  std::vector<anim::Transform> out(in.size());
  EXPECT_EQ(decode_pose(av.layout, body_of(msg), {out, {}}).error(), ProtoError::kNonFinite);
}

// Each scale component, in the decoder's first chunk of 32 entries and past
// it; a frame cut short reports truncated before non_finite.
TEST(PoseFrameValidation, TrsQHalfFloatInfinityRejectedInEveryComponentAndChunk) {
  const Avatar av(anim::make_random_rig(48, 4));
  ASSERT_GT(av.layout.node_count, 40u);
  for (const std::size_t node : {std::size_t(3), std::size_t(av.layout.node_count - 2)}) {
    for (int axis = 0; axis < 3; ++axis) {
      std::vector<anim::Transform> in(av.layout.node_count);
      (&in[node].scale.x)[axis] = -1e9f;  // -inf as a half float
      const auto msg = encode(av.layout, {.encoding = Encoding::kTrsQ, .space = Space::kLocal}, {in, {}});
      std::vector<anim::Transform> out(in.size());
      const auto body = body_of(msg);
      EXPECT_EQ(decode_pose(av.layout, body, {out, {}}).error(), ProtoError::kNonFinite) << node << " " << axis;
      EXPECT_EQ(decode_pose(av.layout, body.first(body.size() - 1), {out, {}}).error(), ProtoError::kTruncated);
      std::vector<std::byte> longer(body.begin(), body.end());
      longer.push_back(std::byte{0});
      EXPECT_EQ(decode_pose(av.layout, longer, {out, {}}).error(), ProtoError::kTrailingBytes);
    }
  }
}

TEST(PoseFrame, EncoderRefusesWhatItCannotWrite) {
  const Avatar& av = demo();
  std::vector<anim::Transform> locals(av.layout.node_count);
  std::vector<std::byte> tiny(20), buf(max_pose_bytes(av.layout, Encoding::kTrsF32));
  EXPECT_EQ(encode_pose(av.layout, {.encoding = Encoding::kTrsF32}, {locals, {}}, tiny).error(), ProtoError::kTooLarge);
  EXPECT_EQ(encode_pose(av.layout, {.encoding = Encoding::kTrsQ, .space = Space::kPalette}, {locals, {}}, buf).error(),
            ProtoError::kUnsupportedEncoding);
  EXPECT_EQ(encode_pose(av.layout, {.encoding = Encoding::kTrsF32}, {std::span(locals).first(2), {}}, buf).error(),
            ProtoError::kBadCount);
}

TEST(Sequence, WrapAroundComparison) {
  EXPECT_TRUE(sequence_newer(1, 0));
  EXPECT_TRUE(sequence_newer(0, 0xFFFFFFFFu));  // wrapped
  EXPECT_FALSE(sequence_newer(0xFFFFFFFFu, 0));
  EXPECT_FALSE(sequence_newer(5, 5));
  EXPECT_EQ(sequence_delta(2, 0xFFFFFFFEu), 4);
  EXPECT_EQ(sequence_delta(0xFFFFFFFEu, 2), -4);
}

namespace {

// A one-node layout and a root-moved TRS_F32 frame of it, written by hand
// (PROTOCOL.md §6): avatar 3, sequence 9, tick 5, clip 2, encoding 2 (TRS_F32),
// space 0, sample time 0.25, count 1, flags 02 00 (root moved); world
// (1.5, 0, -2), yaw pi/2 (f32 0x3fc90fdb); the node at (0, 0.5, 0), identity, scale 1.
PoseLayout one_node_layout() {
  PoseLayout l;
  l.node_count = l.joint_count = 1;
  l.clip_count = 3;
  l.rest_translations = {{0, 0, 0}};
  return l;
}

std::vector<std::byte> root_moved_body() {
  const uint8_t bytes[] = {
      0x03, 0, 0, 0, 0x09, 0, 0, 0, 0x05, 0, 0, 0, 0, 0, 0, 0,  // avatar, sequence, tick
      0x02, 0, 0x02, 0x00, 0x00, 0x00, 0x80, 0x3e, 0x01, 0x00, 0x02, 0x00,  // clip, enc, space, 0.25, count, flags
      0x00, 0x00, 0xc0, 0x3f, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0x00, 0xc0, 0xdb, 0x0f, 0xc9, 0x3f,  // world
      0, 0, 0, 0, 0, 0, 0, 0x3f, 0, 0, 0, 0,  // translation
      0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0, 0x80, 0x3f,  // rotation
      0, 0, 0x80, 0x3f, 0, 0, 0x80, 0x3f, 0, 0, 0x80, 0x3f};  // scale
  std::vector<std::byte> out;
  for (uint8_t b : bytes) out.push_back(std::byte(b));
  return out;
}

}  // namespace

TEST(PoseFrame, RootMovedBlockMatchesHandWrittenBytes) {
  const PoseLayout l = one_node_layout();
  const std::vector<std::byte> want = root_moved_body();
  const anim::Transform node{{0, 0.5f, 0}, {}, {1, 1, 1}};
  const PoseHeader h{.avatar_id = 3, .sequence = 9, .tick = 5, .clip = 2, .encoding = Encoding::kTrsF32,
                     .space = Space::kLocal, .sample_time = 0.25f, .flags = kPoseFlagRootMoved,
                     .world = {{1.5f, 0, -2}, 1.57079633f}};
  const auto msg = encode(l, h, {std::span(&node, 1), {}});
  const auto body = body_of(msg);
  EXPECT_EQ(std::vector<std::byte>(body.begin(), body.end()), want);
  EXPECT_LE(msg.size(), max_pose_bytes(l, Encoding::kTrsF32));
  anim::Transform out;
  const auto d = decode_pose(l, want, {std::span(&out, 1), {}});
  ASSERT_TRUE(d) << to_string(d.error());
  EXPECT_TRUE(d->root_moved());
  EXPECT_EQ(d->world.translation.x, 1.5f);
  EXPECT_EQ(d->world.translation.y, 0.0f);
  EXPECT_EQ(d->world.translation.z, -2.0f);
  EXPECT_EQ(d->world.yaw, 1.57079633f);
  EXPECT_EQ(out.translation.y, 0.5f);
  EXPECT_EQ(out.rotation.w, 1.0f);
}

TEST(PoseFrameValidation, RootMovedBlock) {
  const PoseLayout l = one_node_layout();
  const std::vector<std::byte> good = root_moved_body();
  anim::Transform out;
  auto mutate = [&](std::size_t offset, std::vector<uint8_t> bytes) {
    std::vector<std::byte> b = good;
    for (std::size_t i = 0; i < bytes.size(); ++i) b[offset + i] = std::byte(bytes[i]);
    return decode_pose(l, b, {std::span(&out, 1), {}});
  };
  // Every truncation, inside the block too, is refused.
  for (std::size_t n = 0; n < good.size(); ++n) EXPECT_FALSE(decode_pose(l, std::span(good).first(n), {std::span(&out, 1), {}})) << n;
  EXPECT_EQ(decode_pose_header(std::span(good).first(kPoseHeaderBytes + 15)).error(), ProtoError::kTruncated);
  EXPECT_EQ(mutate(28, {0x00, 0x00, 0xc0, 0x7f}).error(), ProtoError::kNonFinite);  // x NaN
  EXPECT_EQ(mutate(32, {0x00, 0x00, 0x80, 0xff}).error(), ProtoError::kNonFinite);  // y -inf
  EXPECT_EQ(mutate(36, {0x00, 0x00, 0x80, 0x7f}).error(), ProtoError::kNonFinite);  // z +inf
  EXPECT_EQ(mutate(40, {0x00, 0x00, 0xc0, 0x7f}).error(), ProtoError::kNonFinite);  // yaw NaN
  EXPECT_EQ(mutate(40, {0x00, 0x00, 0x80, 0x40}).error(), ProtoError::kOutOfRange);  // yaw 4 > pi
  EXPECT_TRUE(mutate(40, {0xdb, 0x0f, 0x49, 0xc0}));  // yaw -pi (f32) is allowed
  // Without the flag the 16 bytes are payload: one entry too many.
  EXPECT_EQ(mutate(26, {0x00, 0x00}).error(), ProtoError::kTrailingBytes);
  // Both known flags together.
  const auto both = mutate(26, {0x03, 0x00});
  ASSERT_TRUE(both);
  EXPECT_EQ(both->flags, kPoseFlagBlended | kPoseFlagRootMoved);
}

// same_layout is true for a copy and false after any one field changes, the
// sign of a zero included (rest translations compare bit for bit).
TEST(PoseLayout, SameLayoutComparesEveryFieldBitForBit) {
  PoseLayout base;
  base.node_count = 2;
  base.joint_count = 1;
  base.clip_count = 1;
  base.quantization = {.rotation_bits = 15, .translation_bits = 16, .translation_min = {-1, -2, -3}, .translation_max = {1, 2, 3}};
  base.rest_translations = {{0, 1, 0}, {0.0f, 0.5f, 0}};
  EXPECT_TRUE(same_layout(base, base));
  EXPECT_TRUE(same_layout(base, PoseLayout(base)));
  const std::vector<void (*)(PoseLayout&)> changes{
      [](PoseLayout& l) { l.node_count = 3; },
      [](PoseLayout& l) { l.joint_count = 2; },
      [](PoseLayout& l) { l.clip_count = 0; },
      [](PoseLayout& l) { l.quantization.rotation_bits = 14; },
      [](PoseLayout& l) { l.quantization.translation_bits = 12; },
      [](PoseLayout& l) { l.quantization.translation_min.y = -2.5f; },
      [](PoseLayout& l) { l.quantization.translation_max.z = 3.5f; },
      [](PoseLayout& l) { l.rest_translations[1].x = -0.0f; },
      [](PoseLayout& l) { l.rest_translations.pop_back(); },
  };
  for (std::size_t i = 0; i < changes.size(); ++i) {
    PoseLayout changed = base;
    changes[i](changed);
    EXPECT_FALSE(same_layout(base, changed)) << "change " << i;
    EXPECT_FALSE(same_layout(changed, base)) << "change " << i;
  }
}
