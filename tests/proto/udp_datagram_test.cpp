// UDP datagrams (PROTOCOL.md §12): a delta decoded against its baseline is bit
// for bit what TRS_Q's own encoder and decoder give for the same pose, over
// long random runs with loss, reordering, duplicates and random acks, across
// the u32 sequence wrap; sizes against hand-counted bits; and hostile input
// (truncation at every byte, bad counts, ranges, ages, kinds, values).
#include <bit>
#include <cmath>
#include <deque>
#include <map>
#include <random>

#include <gtest/gtest.h>

#include "proto/frame_history.h"
#include "proto/framing.h"
#include "proto/sequence_window.h"
#include "proto/udp_datagram.h"
#include "proto/udp_receiver.h"
#include "proto/udp_sender.h"

using namespace posecast;
using namespace posecast::proto;

namespace {

PoseLayout make_layout(uint16_t nodes, uint32_t seed) {
  std::mt19937 rng(seed);
  std::uniform_real_distribution<float> u(-1.0f, 1.0f);
  PoseLayout l;
  l.node_count = nodes;
  l.joint_count = nodes;
  l.clip_count = 1;
  l.quantization.translation_min = {-2, -2, -2};
  l.quantization.translation_max = {2, 2, 2};
  for (uint16_t i = 0; i < nodes; ++i) l.rest_translations.push_back({u(rng), u(rng), u(rng)});
  return l;
}

anim::Quat random_rotation(std::mt19937& rng) {
  std::normal_distribution<float> n;
  return anim::normalize(anim::Quat{n(rng), n(rng), n(rng), n(rng)});
}

// A pose sequence with every kind of node: still, slow and fast rotation,
// moving translation, scale that comes and goes (flags change), and jumps to a
// random rotation (the largest component changes).
class PoseStream {
 public:
  PoseStream(const PoseLayout& layout, uint32_t seed) : layout_(layout), rng_(seed), locals_(layout.node_count) {
    for (uint16_t i = 0; i < layout.node_count; ++i) {
      kind_.push_back(int(rng_() % 6));
      locals_[i] = {layout.rest_translations[i], random_rotation(rng_), {1, 1, 1}};
    }
  }
  const std::vector<anim::Transform>& next() {
    std::uniform_real_distribution<float> u(-1.0f, 1.0f);
    ++frame_;
    for (uint16_t i = 0; i < layout_.node_count; ++i) {
      anim::Transform& t = locals_[i];
      const float ph = float(frame_) / 30.0f + float(i);
      switch (kind_[i]) {
        case 0: break;  // still
        case 1: t.rotation = anim::multiply(anim::quat_from_axis_angle({0, 1, 0}, 0.002f), t.rotation); break;
        case 2: t.rotation = anim::multiply(anim::quat_from_axis_angle({1, 0, 0}, 0.09f), t.rotation); break;
        case 3: t.translation = {layout_.rest_translations[i].x + 0.3f * std::sin(ph), t.translation.y, t.translation.z}; break;
        case 4: t.scale = (frame_ / 7) % 2 ? anim::Vec3{1, 1, 1} : anim::Vec3{1 + 0.2f * std::sin(ph), 1, 1}; break;
        default:
          if (rng_() % 10 == 0) t.rotation = random_rotation(rng_);
          if (rng_() % 10 == 0) t.translation = rng_() % 2 ? layout_.rest_translations[i] : anim::Vec3{u(rng_), u(rng_), u(rng_)};
      }
    }
    return locals_;
  }

 private:
  const PoseLayout& layout_;
  std::mt19937 rng_;
  std::vector<anim::Transform> locals_;
  std::vector<int> kind_;
  int frame_ = 0;
};

std::vector<QuantizedNode> quantize(const PoseLayout& l, const std::vector<anim::Transform>& locals) {
  const FixedScales f(l.quantization);
  std::vector<QuantizedNode> out;
  for (uint16_t i = 0; i < l.node_count; ++i) out.push_back(quantize_node(l.quantization, f, locals[i], l.rest_translations[i]));
  return out;
}

// The reference: TRS_Q's POSE encoder and decoder.
std::vector<anim::Transform> trs_q_round_trip(const PoseLayout& l, const std::vector<anim::Transform>& locals) {
  std::vector<std::byte> buf(max_pose_bytes(l, Encoding::kTrsQ));
  const PoseHeader h{.encoding = Encoding::kTrsQ, .space = Space::kLocal};
  buf.resize(*encode_pose(l, h, {locals, {}}, buf));
  std::vector<anim::Transform> out(l.node_count);
  EXPECT_TRUE(decode_pose(l, split_message(buf)->body, {out, {}}));
  return out;
}

bool same_bits(const anim::Transform& a, const anim::Transform& b) {
  const float fa[10] = {a.translation.x, a.translation.y, a.translation.z, a.rotation.x, a.rotation.y,
                        a.rotation.z,    a.rotation.w,    a.scale.x,       a.scale.y,    a.scale.z};
  const float fb[10] = {b.translation.x, b.translation.y, b.translation.z, b.rotation.x, b.rotation.y,
                        b.rotation.z,    b.rotation.w,    b.scale.x,       b.scale.y,    b.scale.z};
  for (int k = 0; k < 10; ++k)
    if (std::bit_cast<uint32_t>(fa[k]) != std::bit_cast<uint32_t>(fb[k])) return false;
  return true;
}

PoseDatagramHeader header_for(const PoseLayout& l, uint32_t seq, uint16_t age, uint16_t range) {
  const NodeRange r = datagram_range(l, range);
  return {.token = 0x1122334455667788ull, .avatar_id = 7, .sequence = seq, .tick = 1000 + seq, .clip = 0,
          .encoding = age ? Encoding::kDelta : Encoding::kTrsQ, .baseline_age = age, .sample_time = 0.25f,
          .node_count = l.node_count, .range_first = r.first, .range_count = r.count};
}

std::vector<std::byte> encode_datagram(const PoseLayout& l, const PoseDatagramHeader& h,
                                       std::span<const QuantizedNode> cur, std::span<const QuantizedNode> base) {
  std::vector<std::byte> buf(kMaxDatagramBytes);
  auto n = encode_pose_datagram(l, h, cur, base, buf);
  EXPECT_TRUE(n) << (n ? "" : to_string(n.error()));
  EXPECT_EQ(n.value_or(0), measure_pose_datagram(l, h, cur, base));
  buf.resize(n.value_or(0));
  return buf;
}

struct InFlight {
  int deliver_at;
  std::vector<std::byte> bytes;
};

}  // namespace

// The server's UdpAvatarEncoder and UdpClientAcks, the client's UdpReceiver,
// acks on the wire both ways; datagrams lost, delayed, duplicated and
// reordered; some acks lost or replayed.
TEST(UdpDelta, DecodesBitForBitAsTrsQUnderLossReorderAndRandomAcks) {
  constexpr uint64_t kToken = 0x1122334455667788ull;
  // 23 nodes: one datagram, as the demo; 120 nodes: three ranges (52, 52, 16).
  for (uint16_t nodes : {uint16_t(23), uint16_t(120)}) {
    const PoseLayout l = make_layout(nodes, nodes);
    ASSERT_EQ(datagram_range_count(l), nodes == 23 ? 1 : 3);
    std::mt19937 rng(99 + nodes);
    PoseStream stream(l, nodes);
    UdpAvatarEncoder encoder(l);
    UdpClientAcks acks(kToken);
    acks.track(7);
    UdpReceiver receiver(kToken);
    receiver.add_avatar(7, l);
    std::map<uint32_t, std::vector<anim::Transform>> reference;  // by sequence
    std::deque<InFlight> down, up;
    std::vector<std::byte> old_ack;
    int verified = 0, deltas = 0, replays_dropped = 0;
    const uint32_t first_seq = 0xFFFFFFFFu - 500;  // crosses the wrap
    for (int f = 0; f < 3000; ++f) {
      const uint32_t seq = first_seq + uint32_t(f);
      const auto& locals = stream.next();
      reference[seq] = trs_q_round_trip(l, locals);
      encoder.set_frame(header_for(l, seq, 0, 0), quantize(l, locals));
      const EncodedFrame ef = encoder.frame_for(rng() % 20 == 0 ? std::nullopt : acks.acked(7));
      deltas += ef.encoding == Encoding::kDelta;
      for (std::span<const std::byte> range : ef.ranges) {
        if (rng() % 10 == 0) continue;  // lost
        std::vector<std::byte> bytes(range.begin(), range.end());
        write_token(bytes, kToken);
        down.push_back({f + int(rng() % 4), bytes});
        if (rng() % 20 == 0) down.push_back({f + int(rng() % 6), bytes});  // duplicated
      }
      // Deliver what is due, in a shuffled order (reordering).
      std::vector<std::vector<std::byte>> due;
      for (auto it = down.begin(); it != down.end();)
        if (it->deliver_at <= f) due.push_back(std::move(it->bytes)), it = down.erase(it);
        else ++it;
      std::shuffle(due.begin(), due.end(), rng);
      for (const auto& d : due) {
        const auto r = receiver.receive(d);
        ASSERT_NE(r.outcome, UdpReceiver::Outcome::kMalformed) << to_string(r.error);
        ASSERT_NE(r.outcome, UdpReceiver::Outcome::kWrongToken);
        if (r.outcome != UdpReceiver::Outcome::kFrame) continue;
        const auto& want = reference.at(r.header.sequence);
        for (uint16_t i = 0; i < nodes; ++i)
          ASSERT_TRUE(same_bits(r.locals[i], want[i])) << "sequence " << r.header.sequence << " node " << i;
        ++verified;
      }
      // Acks: sent on most frames, some lost, delayed 0..3 frames; now and
      // then an old one replayed.
      if (rng() % 4 != 0) {
        std::vector<std::byte> a(kMaxDatagramBytes);
        a.resize(*encode(receiver.make_ack(), a));
        if (rng() % 5 != 0) up.push_back({f + int(rng() % 4), a});
        if (old_ack.empty() || rng() % 50 == 0) old_ack = a;
      }
      if (!old_ack.empty() && rng() % 30 == 0) up.push_back({f, old_ack});
      for (auto it = up.begin(); it != up.end();) {
        if (it->deliver_at > f) { ++it; continue; }
        AckDatagram ack;
        ASSERT_TRUE(decode(it->bytes, ack));
        replays_dropped += acks.accept(ack) == UdpClientAcks::Verdict::kReplayed;
        it = up.erase(it);
      }
    }
    EXPECT_GT(verified, 2000) << nodes;
    EXPECT_GT(deltas, 2000) << nodes;
    EXPECT_GT(replays_dropped, 50) << nodes;
    EXPECT_GT(receiver.counters().duplicates, 0u);
    // One encode per frame and baseline age: here one client, so one per frame.
    EXPECT_EQ(encoder.encodes(), 3000u);
  }
}

// Clients whose acks agree share one encode; each distinct baseline age costs
// one; past kSharedBaselinesPerFrame ages the rest get the keyframe.
TEST(UdpDelta, EncodesOncePerFrameAndBaseline) {
  const PoseLayout l = make_layout(23, 6);
  PoseStream stream(l, 6);
  UdpAvatarEncoder encoder(l);
  for (uint32_t seq = 1; seq <= 20; ++seq) encoder.set_frame(header_for(l, seq, 0, 0), quantize(l, stream.next()));
  const uint64_t before = encoder.encodes();
  const EncodedFrame a = encoder.frame_for(19u), b = encoder.frame_for(19u);
  EXPECT_EQ(encoder.encodes(), before + 1);
  EXPECT_EQ(a.ranges[0].data(), b.ranges[0].data());  // the same bytes
  EXPECT_EQ(a.encoding, Encoding::kDelta);
  EXPECT_EQ(a.baseline_age, 1);
  for (uint32_t acked = 18; acked >= 13; --acked) EXPECT_EQ(encoder.frame_for(acked).baseline_age, 20 - acked);
  EXPECT_EQ(encoder.encodes(), before + 7);  // ages 1..7 fill the delta entries (entry 0 is the keyframe's)
  static_assert(kSharedBaselinesPerFrame == 8);
  const EncodedFrame k = encoder.frame_for(12u);  // age 8: no entry left
  EXPECT_EQ(k.encoding, Encoding::kTrsQ);
  EXPECT_EQ(encoder.frame_for(std::nullopt).ranges[0].data(), k.ranges[0].data());
  EXPECT_EQ(encoder.encodes(), before + 8);
  EXPECT_EQ(encoder.frame_for(20u - kMaxBaselineAge - 1).encoding, Encoding::kTrsQ);  // beyond the window
  EXPECT_EQ(encoder.frame_for(25u).encoding, Encoding::kTrsQ);                         // an ack from the future
  // Token: written by the sender per client, zero in the shared bytes.
  auto h = decode_pose_datagram_header(k.ranges[0]);
  ASSERT_TRUE(h);
  EXPECT_EQ(h->token, 0u);
  std::vector<std::byte> copy(k.ranges[0].begin(), k.ranges[0].end());
  write_token(copy, 42);
  EXPECT_EQ(decode_pose_datagram_header(copy)->token, 42u);
}

// A frame's POSE flags ride in every datagram of it, keyframe or delta, in
// every range (PROTOCOL.md §12 byte 7); reserved bits are not encodable.
TEST(UdpDelta, EveryDatagramOfAFrameCarriesItsFlags) {
  const PoseLayout l = make_layout(60, 6);  // two ranges
  PoseStream stream(l, 6);
  UdpAvatarEncoder encoder(l);
  for (uint32_t seq = 1; seq <= 3; ++seq) {
    PoseDatagramHeader h = header_for(l, seq, 0, 0);
    h.flags = seq == 3 ? kPoseFlagBlended : 0;
    encoder.set_frame(h, quantize(l, stream.next()));
  }
  for (const std::optional<uint32_t> acked : {std::optional<uint32_t>{}, std::optional<uint32_t>{2u}}) {
    const EncodedFrame f = encoder.frame_for(acked);
    ASSERT_EQ(f.ranges.size(), 2u);
    for (const auto& d : f.ranges) EXPECT_EQ(decode_pose_datagram_header(d)->flags, kPoseFlagBlended);
  }
  const auto q = quantize(l, stream.next());
  PoseDatagramHeader reserved = header_for(l, 4, 0, 0);
  reserved.flags = 0x0010;
  std::vector<std::byte> buf(kMaxDatagramBytes);
  EXPECT_EQ(measure_pose_datagram(l, reserved, q, {}), 0u);
  EXPECT_FALSE(encode_pose_datagram(l, reserved, q, {}, buf));
}

TEST(UdpDelta, ReceiverDropsWrongTokensUnknownAvatarsAndGarbage) {
  const PoseLayout l = make_layout(23, 2);
  PoseStream stream(l, 2);
  UdpAvatarEncoder encoder(l);
  encoder.set_frame(header_for(l, 5, 0, 0), quantize(l, stream.next()));
  std::vector<std::byte> d(encoder.frame_for(std::nullopt).ranges[0].begin(), encoder.frame_for(std::nullopt).ranges[0].end());
  UdpReceiver rx(9);
  EXPECT_EQ(rx.receive(d).outcome, UdpReceiver::Outcome::kWrongToken);
  write_token(d, 9);
  EXPECT_EQ(rx.receive(d).outcome, UdpReceiver::Outcome::kUnknownAvatar);
  rx.add_avatar(7, l);
  EXPECT_EQ(rx.receive(d).outcome, UdpReceiver::Outcome::kFrame);
  EXPECT_EQ(rx.receive(d).outcome, UdpReceiver::Outcome::kDuplicate);
  rx.clear_frames();
  EXPECT_TRUE(rx.make_ack().count == 0);  // nothing held: nothing acknowledged
  EXPECT_EQ(rx.receive(d).outcome, UdpReceiver::Outcome::kFrame);
  const std::byte garbage[3] = {std::byte{1}, std::byte{2}, std::byte{3}};
  EXPECT_EQ(rx.receive(garbage).outcome, UdpReceiver::Outcome::kMalformed);
  EXPECT_EQ(rx.counters().wrong_token, 1u);
  EXPECT_EQ(rx.counters().malformed, 1u);
  const AckDatagram& ack = rx.make_ack();
  EXPECT_EQ(ack.count, 1);
  EXPECT_EQ(ack.entries[0], (AckEntry{7, 5, 0}));
  EXPECT_EQ(rx.make_ack().packet_sequence, 2u);
  // The server side: the wrong token, then a replay.
  UdpClientAcks acks(9);
  acks.track(7);
  AckDatagram wrong = ack;
  wrong.token = 8;
  EXPECT_EQ(acks.accept(wrong), UdpClientAcks::Verdict::kWrongToken);
  AckDatagram first = ack;
  first.packet_sequence = 0;
  EXPECT_EQ(acks.accept(first), UdpClientAcks::Verdict::kAccepted);
  EXPECT_EQ(acks.acked(7), 5u);
  EXPECT_EQ(acks.accept(first), UdpClientAcks::Verdict::kReplayed);
  first.packet_sequence = 1;
  first.entries[0].newest = 4;  // an older ack never moves the baseline back
  EXPECT_EQ(acks.accept(first), UdpClientAcks::Verdict::kAccepted);
  EXPECT_EQ(acks.acked(7), 5u);
  EXPECT_FALSE(acks.acked(8));  // untracked avatars are ignored
}

// A still avatar costs the header and an empty mask: ceil(n / 8) bytes.
TEST(UdpDelta, StillAvatarIsHeaderPlusEmptyMask) {
  for (uint16_t nodes : {uint16_t(1), uint16_t(8), uint16_t(23), uint16_t(53)}) {
    const PoseLayout l = make_layout(nodes, 5);
    PoseStream stream(l, 5);
    const auto q = quantize(l, stream.next());
    const auto bytes = encode_datagram(l, header_for(l, 10, 1, 0), q, q);
    EXPECT_EQ(bytes.size(), kPoseDatagramHeaderBytes + (nodes + 7u) / 8u) << nodes;
  }
}

// Bits counted by hand from PROTOCOL.md §12's table.
TEST(UdpDelta, SizesMatchHandCountedCodes) {
  const PoseLayout l = make_layout(2, 3);  // R = 15, B = 16
  QuantizedNode a;
  a.flags = 3u << 2;  // largest w, no translation, no scale
  a.rotation[0] = a.rotation[1] = a.rotation[2] = 16384;
  std::vector<QuantizedNode> base{a, a}, cur{a, a};
  // Node 1: component 0 +1 (z = 2: "10" + 4 bits), component 1 -20 (z = 39:
  // "110" + 8 bits), component 2 unchanged ("0"). Mask 2 + flags_changed 1 +
  // 6 + 11 + 1 = 21 bits -> 3 bytes.
  cur[1].rotation[0] += 1;
  cur[1].rotation[1] -= 20;
  EXPECT_EQ(encode_datagram(l, header_for(l, 5, 1, 0), cur, base).size(), kPoseDatagramHeaderBytes + 3);
  // Node 1 gains a translation (flags change, translation in full): mask 2 +
  // 1 + 4 + 21 (rotation as above) + 48 = 76 bits -> 10 bytes.
  cur[1].flags |= 1;
  cur[1].translation[0] = cur[1].translation[1] = cur[1].translation[2] = 40000;
  EXPECT_EQ(encode_datagram(l, header_for(l, 5, 1, 0), cur, base).size(), kPoseDatagramHeaderBytes + 10);
  // Largest component changes: rotation in full (45 bits): 2 + 1 + 4 + 45 + 48 = 100 -> 13 bytes.
  cur[1].flags = uint8_t((cur[1].flags & 3u) | 0u << 2);
  EXPECT_EQ(encode_datagram(l, header_for(l, 5, 1, 0), cur, base).size(), kPoseDatagramHeaderBytes + 13);
  // A difference past the medium class escapes to the full value: 2 + 1 + (3 + 15) + 1 + 1 = 23 -> 3 bytes.
  cur = base;
  cur[1].rotation[0] += 1000;
  EXPECT_EQ(encode_datagram(l, header_for(l, 5, 1, 0), cur, base).size(), kPoseDatagramHeaderBytes + 3);
  std::vector<QuantizedNode> out(2);
  const auto bytes = encode_datagram(l, header_for(l, 5, 1, 0), cur, base);
  ASSERT_TRUE(decode_pose_datagram(l, bytes, base, out));
  EXPECT_EQ(out, cur);
}

TEST(UdpDelta, RangesCoverEveryNodeOnceAndFitADatagram) {
  for (uint16_t nodes : {uint16_t(1), uint16_t(53), uint16_t(54), uint16_t(1024)}) {
    for (uint8_t rb : {uint8_t(kMinRotationBits), uint8_t(15), uint8_t(kMaxRotationBits)}) {
      PoseLayout l = make_layout(nodes, 1);
      l.quantization.rotation_bits = rb;
      l.quantization.translation_bits = uint8_t(kMaxTranslationBits);
      uint32_t next = 0;
      for (uint16_t r = 0; r < datagram_range_count(l); ++r) {
        EXPECT_EQ(datagram_range(l, r).first, next);
        next += datagram_range(l, r).count;
      }
      EXPECT_EQ(next, nodes);
      EXPECT_LE(datagram_range_count(l), 32);
      // Worst case: every node changes flags and every field escapes.
      std::vector<QuantizedNode> base(nodes), cur(nodes);
      for (auto& n : cur) {
        n.flags = 3 | 1u << 2;
        for (auto& c : n.rotation) c = (1u << rb) - 1;
        for (auto& c : n.translation) c = (1u << kMaxTranslationBits) - 1;
        for (auto& c : n.scale) c = 0x3C00;
      }
      for (auto& n : base) n.flags = 3 | 2u << 2;  // same has_t/has_s, other largest: rotation in full
      for (uint16_t r = 0; r < datagram_range_count(l); ++r) {
        EXPECT_LE(measure_pose_datagram(l, header_for(l, 9, 1, r), cur, base), kMaxDatagramBytes);
        EXPECT_LE(measure_pose_datagram(l, header_for(l, 9, 0, r), cur, base), kMaxDatagramBytes);
      }
    }
  }
}

TEST(UdpDatagram, KeyframeRoundTripsAsTrsQ) {
  const PoseLayout l = make_layout(30, 8);
  PoseStream stream(l, 8);
  const auto& locals = stream.next();
  const auto q = quantize(l, locals);
  const auto bytes = encode_datagram(l, header_for(l, 77, 0, 0), q, {});
  std::vector<QuantizedNode> out(30);
  auto h = decode_pose_datagram(l, bytes, {}, out);
  ASSERT_TRUE(h);
  EXPECT_EQ(h->sequence, 77u);
  EXPECT_EQ(h->tick, 1077u);
  EXPECT_EQ(h->token, 0x1122334455667788ull);
  EXPECT_EQ(h->sample_time, 0.25f);
  EXPECT_EQ(out, q);
  const auto want = trs_q_round_trip(l, locals);
  for (uint16_t i = 0; i < 30; ++i) EXPECT_TRUE(same_bits(dequantize_node(l.quantization, out[i], l.rest_translations[i]), want[i]));
}

TEST(UdpDatagram, PoseDatagramValidation) {
  const PoseLayout l = make_layout(60, 4);  // two ranges: 52 + 8
  PoseStream stream(l, 4);
  const auto base = quantize(l, stream.next());
  const auto cur = quantize(l, stream.next());
  std::vector<QuantizedNode> out(60);
  for (uint16_t age : {uint16_t(0), uint16_t(1)}) {
    const auto good = encode_datagram(l, header_for(l, 3, age, 0), cur, base);
    ASSERT_TRUE(decode_pose_datagram(l, good, base, out));
    for (std::size_t n = 0; n < good.size(); ++n)
      EXPECT_EQ(decode_pose_datagram(l, std::span(good).first(n), base, out).error(), ProtoError::kTruncated) << n;
    auto longer = good;
    longer.push_back(std::byte{0});
    EXPECT_EQ(decode_pose_datagram(l, longer, base, out).error(), ProtoError::kTrailingBytes);
    auto mutate = [&](std::size_t at, std::initializer_list<uint8_t> v) {
      auto m = good;
      std::size_t i = at;
      for (uint8_t b : v) m[i++] = std::byte(b);
      return decode_pose_datagram(l, m, base, out);
    };
    EXPECT_EQ(mutate(0, {0x50, 0x43, 0x53, 0x54}).error(), ProtoError::kBadMagic);  // a TCP magic
    EXPECT_EQ(mutate(4, {3}).error(), ProtoError::kUnknownType);
    EXPECT_EQ(mutate(4, {2}).error(), ProtoError::kUnknownType);  // an ack kind is not a pose
    EXPECT_EQ(mutate(5, {1}).error(), ProtoError::kUnsupportedEncoding);
    EXPECT_EQ(mutate(5, {5}).error(), ProtoError::kUnsupportedEncoding);
    EXPECT_EQ(mutate(6, {uint8_t(age ? 0 : 1)}).error(), ProtoError::kOutOfRange);  // age against encoding
    if (age) {
      EXPECT_EQ(mutate(6, {32}).error(), ProtoError::kOutOfRange);  // past kMaxBaselineAge
    }
    // Byte 7 is the POSE flags: bit 0 (blended) and bits 2-3 (lod 0..2)
    // decode, bit 1 (root moved) adds a block (UdpDatagram.RootMovedBlock);
    // lod 3 and bits 4-7 are reserved.
    EXPECT_EQ(mutate(7, {0x01})->flags, kPoseFlagBlended);
    EXPECT_EQ(mutate(7, {0x08})->flags, 0x08);  // lod 2: every 4th tick
    EXPECT_EQ(mutate(7, {0x0C}).error(), ProtoError::kBadReserved);
    for (uint8_t bit = 4; bit < 8; ++bit)
      EXPECT_EQ(mutate(7, {uint8_t(1u << bit)}).error(), ProtoError::kBadReserved) << int(bit);
    EXPECT_EQ(mutate(32, {5, 0}).error(), ProtoError::kOutOfRange);                    // clip >= clip_count
    EXPECT_EQ(mutate(34, {59, 0}).error(), ProtoError::kBadCount);                     // node_count != layout
    EXPECT_EQ(mutate(34, {0, 0}).error(), ProtoError::kBadCount);
    EXPECT_EQ(mutate(34, {0x01, 0x04}).error(), ProtoError::kBadCount);                // 1025 > kMaxWireNodes
    EXPECT_EQ(mutate(36, {0, 0, 0xC0, 0x7F}).error(), ProtoError::kNonFinite);        // NaN sample time
    EXPECT_EQ(mutate(40, {1, 0}).error(), ProtoError::kOutOfRange);                    // not a range start
    EXPECT_EQ(mutate(42, {51, 0}).error(), ProtoError::kOutOfRange);                   // not the range's length
    EXPECT_EQ(mutate(42, {0, 0}).error(), ProtoError::kOutOfRange);
    EXPECT_EQ(mutate(40, {52, 0, 52, 0}).error(), ProtoError::kOutOfRange);           // past node_count
    std::vector<QuantizedNode> small(59);
    EXPECT_EQ(decode_pose_datagram(l, good, base, small).error(), ProtoError::kBadCount);
    if (age) {
      EXPECT_EQ(decode_pose_datagram(l, good, {}, out).error(), ProtoError::kNoBaseline);
    }
    std::vector<std::byte> huge(kMaxDatagramBytes + 1);
    std::copy(good.begin(), good.end(), huge.begin());
    EXPECT_EQ(decode_pose_datagram(l, huge, base, out).error(), ProtoError::kTooLarge);
  }
}

// Values a hostile delta can name that TRS_Q cannot: a difference past the
// field's width, a scale that decodes to infinity.
TEST(UdpDatagram, DeltaValueValidation) {
  const PoseLayout l = make_layout(1, 2);
  QuantizedNode b;
  b.flags = 2 | 3u << 2;  // scale present
  b.rotation[0] = 0;
  b.scale[0] = b.scale[1] = b.scale[2] = 0x3C00;
  std::vector<QuantizedNode> base{b}, out(1);
  // Payload by hand: mask 1, flags_changed 0, component 0 "10" + z-1 = 0
  // (z = 1: -1, below 0), then "0" "0" and scales "0" x3. 1+1+6+1+1+3 = 13 bits.
  auto hand = encode_datagram(l, header_for(l, 2, 1, 0), base, base);
  hand.resize(kPoseDatagramHeaderBytes);
  uint32_t bits = 1 | 0 << 1 | 1 << 2 | 0 << 3 | 0 << 4;  // 4 bits of z - 1 = 0 at 4..7
  hand.push_back(std::byte(uint8_t(bits)));
  hand.push_back(std::byte{0});
  EXPECT_EQ(decode_pose_datagram(l, hand, base, out).error(), ProtoError::kOutOfRange);
  // Scale x +2 (z = 4) from 0x7BFF, the largest finite half, to 0x7C01 (NaN).
  base[0].scale[0] = 0x7BFF;
  std::vector<QuantizedNode> cur = base;
  cur[0].scale[0] = 0x7C01;
  const auto nan = encode_datagram(l, header_for(l, 2, 1, 0), cur, base);
  EXPECT_EQ(decode_pose_datagram(l, nan, base, out).error(), ProtoError::kNonFinite);
  EXPECT_EQ(decode_pose_datagram(l, encode_datagram(l, header_for(l, 2, 0, 0), cur, base), {}, out).error(),
            ProtoError::kNonFinite);
}

TEST(UdpDatagram, AckRoundTripAndValidation) {
  AckDatagram a;
  a.token = 0xA1B2C3D4E5F60718ull;
  a.packet_sequence = 9;
  a.count = 2;
  a.entries[0] = {1, 100, 0x80000001u};
  a.entries[1] = {2, 5, 0};
  std::vector<std::byte> buf(kMaxDatagramBytes);
  buf.resize(*encode(a, buf));
  EXPECT_EQ(buf.size(), 20u + 2 * 12u);
  EXPECT_EQ(buf.size(), measure(a));
  AckDatagram b;
  ASSERT_TRUE(decode(buf, b));
  EXPECT_EQ(b.token, a.token);
  EXPECT_EQ(b.packet_sequence, 9u);
  ASSERT_EQ(b.count, 2);
  EXPECT_EQ(b.entries[0], a.entries[0]);
  EXPECT_EQ(b.entries[1], a.entries[1]);
  for (std::size_t n = 0; n < buf.size(); ++n) EXPECT_EQ(decode(std::span(buf).first(n), b).error(), ProtoError::kTruncated) << n;
  auto longer = buf;
  longer.push_back(std::byte{0});
  EXPECT_EQ(decode(longer, b).error(), ProtoError::kTrailingBytes);
  auto m = buf;
  m[5] = std::byte{1};
  EXPECT_EQ(decode(m, b).error(), ProtoError::kBadReserved);
  m = buf;
  m[6] = std::byte{99};  // count 99 > 98
  EXPECT_EQ(decode(m, b).error(), ProtoError::kBadCount);
  m = buf;
  m[4] = std::byte{1};
  EXPECT_EQ(decode(m, b).error(), ProtoError::kUnknownType);
  m = buf;
  m[3] = std::byte{0x54};
  EXPECT_EQ(decode(m, b).error(), ProtoError::kBadMagic);
  a.count = kMaxAcksPerDatagram;
  std::vector<std::byte> full(kMaxDatagramBytes);
  EXPECT_EQ(encode(a, full).value_or(0), kAckDatagramHeaderBytes + kMaxAcksPerDatagram * kAckEntryBytes);
  a.count = kMaxAcksPerDatagram + 1;
  EXPECT_EQ(encode(a, full).error(), ProtoError::kBadCount);
}

TEST(SequenceWindow, RecordsNewestLateDuplicateAndTooOld) {
  using A = SequenceWindow::Arrival;
  SequenceWindow w;
  EXPECT_TRUE(w.empty());
  EXPECT_EQ(w.record(0xFFFFFFFEu), A::kNewest);
  EXPECT_EQ(w.record(1), A::kNewest);  // across the wrap: +3
  EXPECT_EQ(w.newest(), 1u);
  EXPECT_EQ(w.bits(), 0b100u);  // 0xFFFFFFFE = newest - 3 -> bit 2
  EXPECT_EQ(w.record(0), A::kLate);
  EXPECT_EQ(w.bits(), 0b101u);
  EXPECT_EQ(w.record(0), A::kDuplicate);
  EXPECT_EQ(w.record(1), A::kDuplicate);
  EXPECT_TRUE(w.contains(0xFFFFFFFEu));
  EXPECT_FALSE(w.contains(0xFFFFFFFFu));
  EXPECT_EQ(w.record(34), A::kNewest);  // +33: the old newest (1) is bit 32, out of reach
  EXPECT_EQ(w.bits(), 0u);
  EXPECT_EQ(w.record(2), A::kLate);      // 32 before: the last bit
  EXPECT_EQ(w.bits(), 0x80000000u);
  EXPECT_EQ(w.record(1), A::kTooOld);
  EXPECT_EQ(w.record(0x80000000u + 40), A::kTooOld);  // more than half the range ahead reads as behind
  EXPECT_TRUE(ack_covers(10, 0b1, 9));
  EXPECT_FALSE(ack_covers(10, 0b1, 8));
  EXPECT_TRUE(ack_covers(10, 0, 10));
  EXPECT_FALSE(ack_covers(10, 0xFFFFFFFFu, 11));
  EXPECT_TRUE(ack_covers(10, 0x80000000u, 10u - 32u));
}

TEST(FrameHistory, AssemblesRangesAndKeepsBaselinesAcrossTheWrap) {
  FrameHistory h(4, 3);
  const uint32_t s = 0xFFFFFFFFu;
  auto f = h.frame_for(s);
  ASSERT_EQ(f.size(), 4u);
  f[0].flags = 1;
  EXPECT_FALSE(h.mark_range(s, 0));
  EXPECT_FALSE(h.mark_range(s, 2));
  EXPECT_TRUE(h.complete(s).empty());
  EXPECT_TRUE(h.has_range(s, 2));
  EXPECT_FALSE(h.has_range(s, 1));
  EXPECT_TRUE(h.mark_range(s, 1));
  EXPECT_FALSE(h.mark_range(s, 1));  // completes only once
  ASSERT_EQ(h.complete(s).size(), 4u);
  EXPECT_EQ(h.complete(s)[0].flags, 1);
  // The next 31 sequences (across the wrap) take other slots.
  for (uint32_t k = 1; k <= kMaxBaselineAge; ++k) {
    ASSERT_FALSE(h.frame_for(s + k).empty());
    h.mark_complete(s + k);
    EXPECT_FALSE(h.complete(s).empty()) << k;
  }
  // 32 later reuses s's slot; s itself is then too old to write.
  ASSERT_FALSE(h.frame_for(s + 32).empty());
  EXPECT_TRUE(h.complete(s).empty());
  EXPECT_TRUE(h.frame_for(s).empty());
  EXPECT_TRUE(h.complete(s + 32).empty());  // cleared, no range yet
  h.clear();
  EXPECT_TRUE(h.complete(s + 1).empty());
}

// Root moved (PROTOCOL.md §12): every range's datagram carries the world
// transform block after the 44-byte header, so each decodes alone; the
// ranges are the same with and without it, and the block is checked.
TEST(UdpDatagram, RootMovedBlock) {
  const PoseLayout l = make_layout(60, 4);  // two ranges: 52 + 8
  ASSERT_EQ(datagram_range_nodes(l.quantization), 52);
  PoseStream stream(l, 4);
  const auto base = quantize(l, stream.next());
  const auto cur = quantize(l, stream.next());
  const WorldTransform world{{1.5f, 0, -2}, 1.57079633f};
  for (uint16_t age : {uint16_t(0), uint16_t(1)}) {
    for (uint16_t r = 0; r < 2; ++r) {
      PoseDatagramHeader h = header_for(l, 3, age, r);
      const auto plain = encode_datagram(l, h, cur, base);
      h.flags = kPoseFlagRootMoved;
      h.world = world;
      const auto good = encode_datagram(l, h, cur, base);
      ASSERT_EQ(good.size(), plain.size() + kWorldTransformBytes);
      ASSERT_LE(good.size(), kMaxDatagramBytes);
      // f32 1.5 = 00 00 c0 3f, -2 = 00 00 00 c0, pi/2 = db 0f c9 3f, right after the header.
      const uint8_t block[] = {0, 0, 0xc0, 0x3f, 0, 0, 0, 0, 0, 0, 0, 0xc0, 0xdb, 0x0f, 0xc9, 0x3f};
      for (std::size_t i = 0; i < 16; ++i) EXPECT_EQ(good[kPoseDatagramHeaderBytes + i], std::byte(block[i])) << i;
      // The rest is the plain datagram's payload.
      for (std::size_t i = kPoseDatagramHeaderBytes; i < plain.size(); ++i)
        EXPECT_EQ(good[i + kWorldTransformBytes], plain[i]) << i;
      std::vector<QuantizedNode> out(60), plain_out(60);
      const auto d = decode_pose_datagram(l, good, base, out);
      ASSERT_TRUE(d) << to_string(d.error());
      EXPECT_EQ(d->world, world);
      ASSERT_TRUE(decode_pose_datagram(l, plain, base, plain_out));
      EXPECT_EQ(out, plain_out);
      for (std::size_t n = 0; n < good.size(); ++n)
        EXPECT_EQ(decode_pose_datagram(l, std::span(good).first(n), base, out).error(), ProtoError::kTruncated) << n;
      auto mutate = [&](std::size_t at, std::initializer_list<uint8_t> v) {
        auto m = good;
        std::size_t i = at;
        for (uint8_t b : v) m[i++] = std::byte(b);
        return decode_pose_datagram(l, m, base, out);
      };
      EXPECT_EQ(mutate(44, {0, 0, 0xc0, 0x7f}).error(), ProtoError::kNonFinite);  // x NaN
      EXPECT_EQ(mutate(52, {0, 0, 0x80, 0xff}).error(), ProtoError::kNonFinite);  // z -inf
      EXPECT_EQ(mutate(56, {0, 0, 0xc0, 0x7f}).error(), ProtoError::kNonFinite);  // yaw NaN
      EXPECT_EQ(mutate(56, {0, 0, 0x80, 0x40}).error(), ProtoError::kOutOfRange);  // yaw 4 > pi
    }
  }
}
