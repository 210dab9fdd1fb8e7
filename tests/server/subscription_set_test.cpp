// The peer policy without a socket: byte accounting against hand-computed
// sizes, re-subscribe reuse, nothing subscribed after a close, latest-wins with
// drop counting, the reply-queue bound and the slow-peer verdicts with an
// injected clock.
#include <chrono>
#include <cstring>

#include <gtest/gtest.h>

#include "server/scene.h"
#include "server/subscription_set.h"

using namespace posecast::server;
using namespace std::chrono_literals;

namespace {

struct Fixture {
  std::vector<LoadedAvatar> loaded = *load_scene(demo_scene(2));
  AvatarSim a{0, loaded[0]}, b{1, loaded[1]};
  MemoryBudget server_budget;
  PeerLimits limits;
  ServerStats stats;
};

SubscriptionSet::Bytes message(std::size_t n) { return std::make_shared<const std::vector<std::byte>>(n); }

// Takes a batch as a transport would; returns the spans it was given.
std::vector<std::span<const std::byte>> take(SubscriptionSet& s) {
  std::vector<std::span<const std::byte>> out;
  s.take_batch([&](std::span<const std::byte> b) { out.push_back(b); });
  return out;
}

// What SessionRegistry::fan_out does for one stream: the tick's newest frame
// (`size` bytes of `fill`) into the avatar's shared frames, as its io_latest.
void fan_out(AvatarSim& a, uint32_t sequence, std::size_t size, std::byte fill = {}) {
  PoseStream::Slot slot;
  slot.bytes = std::make_unique<std::byte[]>(size);
  std::memset(slot.bytes.get(), int(fill), size);
  slot.size = size;
  slot.sequence = sequence;
  a.io_latest()[std::size_t(StreamKind::kTrsQ)] = &a.io_frames(StreamKind::kTrsQ)->take(slot);
}

}  // namespace

TEST(SubscriptionSet, ChargesWhatItHoldsAndReleasesEverything) {
  Fixture f;
  {
    SubscriptionSet s(f.server_budget, f.limits, f.stats);
    ASSERT_FALSE(s.queue(message(1000), true));
    EXPECT_EQ(s.account().held(), 1000u);
    EXPECT_EQ(f.server_budget.used, 1000u);
    ASSERT_EQ(s.subscribe(f.a, StreamKind::kMat43Model, 1), SubscriptionSet::Subscribed::kAdded);
    // Two frame slots of the largest MAT43 frame: 48 bytes a joint plus headers.
    const std::size_t slots = 2 * f.a.max_frame_bytes(StreamKind::kMat43Model);
    EXPECT_GE(slots, 2 * 48 * f.a.joint_count());
    EXPECT_GE(s.account().held(), 1000 + slots);
    if constexpr (sizeof(void*) == 8) {
      EXPECT_EQ(s.account().held(), 1000 + slots + 240) << "PROTOCOL.md §3: 240 bytes of bookkeeping per subscription";
    }
    EXPECT_EQ(f.server_budget.used, s.account().held());
    // Written: the message is released, the subscription's slots stay.
    EXPECT_EQ(take(s).size(), 1u);
    s.write_done();
    EXPECT_GE(s.account().held(), slots);
    EXPECT_LT(s.account().held(), slots + 1000);
    // Unsubscribed and written once more: nothing is held.
    EXPECT_TRUE(s.unsubscribe(f.a.id()));
    ASSERT_FALSE(s.queue(message(10), true));
    EXPECT_EQ(take(s).size(), 1u);
    s.write_done();
    EXPECT_EQ(s.account().held(), 0u);
    ASSERT_FALSE(s.queue(message(500), true));
    ASSERT_EQ(s.subscribe(f.b, StreamKind::kTrsQ, 1), SubscriptionSet::Subscribed::kAdded);
  }
  EXPECT_EQ(f.server_budget.used, 0u) << "a destroyed peer returns every byte";
}

TEST(SubscriptionSet, ResubscribingTheSameKindReusesTheSubscription) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  AvatarSim* const avatars[] = {&f.a};
  // Its SKELETON and two frame slots, plus a little bookkeeping.
  const std::size_t payload = f.a.skeleton_message()->size() + 2 * f.a.max_frame_bytes(StreamKind::kTrsQ);
  const std::size_t first_cost = s.subscribe_cost(avatars, StreamKind::kTrsQ);
  EXPECT_GE(first_cost, payload);
  EXPECT_LT(first_cost, payload + 512);
  ASSERT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1), SubscriptionSet::Subscribed::kAdded);
  const std::size_t held = s.account().held();
  ASSERT_FALSE(s.queue(message(8), true));
  take(s);  // a write stuck in flight: nothing can be freed meanwhile
  for (uint32_t d = 1; d <= 1000; ++d) ASSERT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1 + d % 7), SubscriptionSet::Subscribed::kUpdated);
  EXPECT_EQ(s.account().held(), held + 8) << "a same-kind re-subscribe allocates nothing";
  EXPECT_EQ(s.subscribe_cost(avatars, StreamKind::kTrsQ), 0u);
  EXPECT_EQ(s.subscribed_ids(), std::vector<uint32_t>{0});
  EXPECT_EQ(f.a.stream(StreamKind::kTrsQ).subscribers.load(), 1u);
}

TEST(SubscriptionSet, KindChangesWhileAWriteStallsAreChargedUntilWritten) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  ASSERT_FALSE(s.queue(message(8), true));
  take(s);
  const StreamKind kinds[] = {StreamKind::kMat43Model, StreamKind::kTrsQ};
  std::size_t expected_slots = 0;
  for (int i = 0; i < 10; ++i) {
    s.subscribe(f.a, kinds[i % 2], 1);
    expected_slots += 2 * f.a.max_frame_bytes(kinds[i % 2]);
  }
  EXPECT_GE(s.account().held(), expected_slots) << "ended subscriptions still in a batch stay charged";
  EXPECT_EQ(s.subscription_count(), 1u);
  EXPECT_EQ(f.a.stream(StreamKind::kMat43Model).subscribers.load(), 0u);
  EXPECT_EQ(f.a.stream(StreamKind::kTrsQ).subscribers.load(), 1u);
  s.write_done();
  EXPECT_LT(s.account().held(), 2 * f.a.max_frame_bytes(StreamKind::kTrsQ) + 256);
}

TEST(SubscriptionSet, NothingIsSubscribedAfterRelease) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  s.subscribe(f.a, StreamKind::kTrsQ, 1);
  s.subscribe(f.b, StreamKind::kMat43Palette, 1);
  EXPECT_EQ(f.a.stream(StreamKind::kTrsQ).subscribers.load(), 1u);
  s.release_all();
  EXPECT_EQ(f.a.stream(StreamKind::kTrsQ).subscribers.load(), 0u);
  EXPECT_EQ(f.b.stream(StreamKind::kMat43Palette).subscribers.load(), 0u);
  EXPECT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1), SubscriptionSet::Subscribed::kClosed);
  EXPECT_EQ(f.a.stream(StreamKind::kTrsQ).subscribers.load(), 0u) << "the tick would encode for nobody";
  EXPECT_EQ(s.subscription_count(), 0u);
}

TEST(SubscriptionSet, LatestFrameWinsAndReplacedFramesCountAsDropped) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  s.subscribe(f.a, StreamKind::kTrsQ, 2);
  auto offer = [&](uint32_t sequence, std::byte fill) {
    fan_out(f.a, sequence, 16, fill);
    s.offer_frames();
  };
  offer(1, std::byte{1});  // not a multiple of the divisor: not this subscriber's
  EXPECT_TRUE(take(s).empty());
  offer(2, std::byte{2});
  offer(4, std::byte{4});  // replaces the unsent frame 2
  EXPECT_EQ(f.stats.dropped_frames.load(), 1u);
  const auto batch = take(s);
  ASSERT_EQ(batch.size(), 1u);
  EXPECT_EQ(batch[0].size(), 16u);
  EXPECT_EQ(batch[0][0], std::byte{4});
  EXPECT_EQ(f.stats.frames_sent.load(), 1u);
  offer(6, std::byte{6});  // while the batch is in flight: pending, not dropped
  EXPECT_EQ(f.stats.dropped_frames.load(), 1u);
  EXPECT_TRUE(take(s).empty()) << "one batch in flight at a time";
  s.write_done();
  ASSERT_EQ(take(s).size(), 1u);
}

// Regression: after a late tick the tick published frames 4 and 6 before
// the I/O thread woke; only 8 was taken, and the two frames nobody was sent
// were not counted anywhere.
TEST(SubscriptionSet, FramesPublishedBetweenTwoFanOutsCountAsDropped) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  s.subscribe(f.a, StreamKind::kTrsQ, 2);
  fan_out(f.a, 2, 8);
  s.offer_frames();
  ASSERT_EQ(take(s).size(), 1u);
  s.write_done();
  fan_out(f.a, 8, 8);  // 4 and 6 were this subscription's too
  s.offer_frames();
  EXPECT_EQ(f.stats.dropped_frames.load(), 2u);
  ASSERT_EQ(take(s).size(), 1u);
  s.write_done();
  fan_out(f.a, 10, 8);
  s.offer_frames();
  EXPECT_EQ(f.stats.dropped_frames.load(), 2u);
}

TEST(SubscriptionSet, TooManyQueuedRepliesOrBytesCloseThePeer) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  for (std::size_t i = 0; i < kMaxQueuedReplies; ++i) ASSERT_FALSE(s.queue(message(10), true));
  EXPECT_TRUE(s.queue(message(10), true));
  f.limits.client_budget_bytes = 1000;
  SubscriptionSet small(f.server_budget, f.limits, f.stats);
  ASSERT_FALSE(small.queue(message(600), false));
  const auto why = small.queue(message(600), false);
  ASSERT_TRUE(why);
  EXPECT_NE(why->find("memory budget"), std::string::npos) << *why;
}

TEST(SubscriptionSet, SlowPeerVerdicts) {
  Fixture f;
  f.limits.write_timeout = 100ms;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  ASSERT_FALSE(s.queue(message(10), true));
  take(s);
  const auto start = SubscriptionSet::Clock::now();
  EXPECT_FALSE(s.slow_verdict(start + 50ms));
  const auto stalled = s.slow_verdict(start + 200ms);
  ASSERT_TRUE(stalled);
  EXPECT_NE(stalled->find("write stalled"), std::string::npos);

  SubscriptionSet dropper(f.server_budget, f.limits, f.stats);
  dropper.subscribe(f.a, StreamKind::kTrsQ, 1);
  for (uint32_t seq = 1; seq <= 10; ++seq) fan_out(f.a, seq, 8), dropper.offer_frames();  // 9 of 10 replaced
  const auto too_slow = dropper.slow_verdict(SubscriptionSet::Clock::now() + 150ms);
  ASSERT_TRUE(too_slow);
  EXPECT_NE(too_slow->find("dropped 9 of 10"), std::string::npos) << *too_slow;
}

// The fan-out passes its round's start to every session's take_batch rather
// than each reading the clock: the stall is measured from that time.
TEST(SubscriptionSet, AStallIsMeasuredFromTheStartGivenToTheBatch) {
  Fixture f;
  f.limits.write_timeout = 100ms;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  ASSERT_FALSE(s.queue(message(10), true));
  const auto round = SubscriptionSet::Clock::now() + 1h;  // far from the clock: only the given time can explain the verdicts
  ASSERT_EQ(s.take_batch([](std::span<const std::byte>) {}, round), 1u);
  EXPECT_FALSE(s.slow_verdict(round + 50ms));
  EXPECT_TRUE(s.slow_verdict(round + 101ms));
}

// Fill (PROTOCOL.md §6) is a second count on the stream: it follows the
// subscription's kind, ends with unsubscribe, and with release_all (a closed
// peer; before, a closed peer's fill count stayed up, the tick kept filling,
// and the count pointed into an avatar that a removal could free).
TEST(SubscriptionSet, FillCountFollowsTheSubscriptionAndEndsWithIt) {
  Fixture f;
  auto fills = [&](StreamKind k) { return f.a.stream(k).fill_subscribers.load(); };
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  ASSERT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1, false, true), SubscriptionSet::Subscribed::kAdded);
  EXPECT_EQ(fills(StreamKind::kTrsQ), 1u);
  EXPECT_TRUE(s.params(f.a.id())->fill);
  ASSERT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1, false, false), SubscriptionSet::Subscribed::kUpdated);
  EXPECT_EQ(fills(StreamKind::kTrsQ), 0u);
  ASSERT_EQ(s.subscribe(f.a, StreamKind::kTrsQ, 1, false, true), SubscriptionSet::Subscribed::kUpdated);
  ASSERT_EQ(s.subscribe(f.a, StreamKind::kMat43Palette, 1, false, true), SubscriptionSet::Subscribed::kUpdated);
  EXPECT_EQ(fills(StreamKind::kTrsQ), 0u);
  EXPECT_EQ(fills(StreamKind::kMat43Palette), 1u);
  EXPECT_TRUE(s.unsubscribe(f.a.id()));
  EXPECT_EQ(fills(StreamKind::kMat43Palette), 0u);
  ASSERT_EQ(s.subscribe(f.b, StreamKind::kTrsF32, 1, false, true), SubscriptionSet::Subscribed::kAdded);
  EXPECT_EQ(f.b.stream(StreamKind::kTrsF32).fill_subscribers.load(), 1u);
  s.release_all();
  EXPECT_EQ(f.b.stream(StreamKind::kTrsF32).fill_subscribers.load(), 0u);
  EXPECT_EQ(f.b.stream(StreamKind::kTrsF32).subscribers.load(), 0u);
}

// The fan-out copies each stream's frame once: every subscriber's batch
// gathers from the same bytes (before, each subscription copied the frame
// into slots of its own).
TEST(SubscriptionSet, SubscribersOfAStreamShareOneCopyOfItsFrame) {
  Fixture f;
  SubscriptionSet one(f.server_budget, f.limits, f.stats), two(f.server_budget, f.limits, f.stats);
  one.subscribe(f.a, StreamKind::kTrsQ, 1);
  two.subscribe(f.a, StreamKind::kTrsQ, 1);
  fan_out(f.a, 1, 16, std::byte{7});
  one.offer_frames();
  two.offer_frames();
  const auto a = take(one), b = take(two);
  ASSERT_EQ(a.size(), 1u);
  ASSERT_EQ(b.size(), 1u);
  EXPECT_EQ(a[0].data(), b[0].data());
  EXPECT_EQ(a[0].size(), 16u);
  EXPECT_EQ(a[0][15], std::byte{7});
  EXPECT_EQ(f.a.io_frames(StreamKind::kTrsQ)->allocated(), 1u);
}

// A frame in a write in flight keeps its bytes while later fan-outs reuse the
// stream's other frames, and after its avatar is removed and freed (ASan
// checks the reads); in steady state the stream holds three frames.
TEST(SubscriptionSet, AFrameInFlightOutlivesLaterFanOutsAndItsAvatar) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  auto avatar = std::make_unique<AvatarSim>(7, f.loaded[0]);
  s.subscribe(*avatar, StreamKind::kTrsQ, 1);
  for (uint32_t seq = 1; seq <= 50; ++seq) {  // a fast peer: each write done before the next fan-out
    fan_out(*avatar, seq, 16, std::byte(seq));
    s.offer_frames();
    ASSERT_EQ(take(s).size(), 1u);
    s.write_done();
  }
  EXPECT_LE(avatar->io_frames(StreamKind::kTrsQ)->allocated(), 3u);
  fan_out(*avatar, 51, 16, std::byte{51});
  s.offer_frames();
  const auto in_flight = take(s);
  ASSERT_EQ(in_flight.size(), 1u);
  for (uint32_t seq = 52; seq <= 60; ++seq) fan_out(*avatar, seq, 16, std::byte(seq)), s.offer_frames();
  EXPECT_EQ(in_flight[0][0], std::byte{51});
  EXPECT_TRUE(s.unsubscribe(7));  // the avatar is removed: no subscription points at it after this
  avatar.reset();
  EXPECT_EQ(in_flight[0][0], std::byte{51});
  EXPECT_EQ(in_flight[0][15], std::byte{51});
  s.write_done();
}

// A subscription that ends with a frame pending sends nothing more, and its
// frame goes back to the stream at the next take: two later fan-outs find a
// spare, so the stream holds two frames (the newest and one spare), not a
// third for the ended subscription.
TEST(SubscriptionSet, ASubscriptionEndedWithAFramePendingLetsItGoAtTheNextTake) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  s.subscribe(f.a, StreamKind::kTrsQ, 1);
  s.subscribe(f.b, StreamKind::kTrsQ, 1);
  fan_out(f.a, 1, 16, std::byte{1});
  fan_out(f.b, 1, 16, std::byte{2});
  s.offer_frames();
  EXPECT_TRUE(s.unsubscribe(f.a.id()));
  const auto batch = take(s);
  ASSERT_EQ(batch.size(), 1u) << "only the live subscription's frame";
  EXPECT_EQ(batch[0][0], std::byte{2});
  s.write_done();
  fan_out(f.a, 2, 16);
  fan_out(f.a, 3, 16);
  EXPECT_EQ(f.a.io_frames(StreamKind::kTrsQ)->allocated(), 2u);
  // With nothing offered since, a write's completion finds no batch.
  EXPECT_TRUE(take(s).empty());
  EXPECT_FALSE(s.writing());
}

// The frames of a batch in flight are let go at write_done, whichever of
// its subscriptions ended meanwhile; a later batch takes only new frames.
TEST(SubscriptionSet, WriteDoneLetsEveryFrameOfTheBatchGo) {
  Fixture f;
  SubscriptionSet s(f.server_budget, f.limits, f.stats);
  s.subscribe(f.a, StreamKind::kTrsQ, 1);
  s.subscribe(f.b, StreamKind::kTrsQ, 1);
  fan_out(f.a, 1, 16);
  fan_out(f.b, 1, 16);
  s.offer_frames();
  ASSERT_EQ(take(s).size(), 2u);
  s.subscribe(f.a, StreamKind::kMat43Model, 1);  // a kind change while the batch is in flight
  fan_out(f.a, 2, 16);
  fan_out(f.a, 3, 16);
  EXPECT_EQ(f.a.io_frames(StreamKind::kTrsQ)->allocated(), 3u) << "the frame in flight, the newest, a spare";
  s.write_done();
  for (uint32_t seq = 4; seq < 14; ++seq) fan_out(f.a, seq, 16);
  EXPECT_EQ(f.a.io_frames(StreamKind::kTrsQ)->allocated(), 3u) << "later fan-outs allocate nothing";
  fan_out(f.b, 2, 16);
  s.offer_frames();
  EXPECT_EQ(take(s).size(), 1u) << "b's new frame; a's TRS_Q subscription ended";
}

// Erasing ended subscriptions closes up the set: the ones after them keep
// what they were subscribed with and their counts, take their own frames,
// and are still found (changed, unsubscribed) by their avatar.
TEST(SubscriptionSet, SubscriptionsAfterErasedOnesKeepTheirParametersAndFrames) {
  std::vector<LoadedAvatar> loaded = *load_scene(demo_scene(4));
  AvatarSim a{0, loaded[0]}, b{1, loaded[1]}, c{2, loaded[2]}, d{3, loaded[3]};
  MemoryBudget server_budget;
  PeerLimits limits;
  ServerStats stats;
  SubscriptionSet s(server_budget, limits, stats);
  s.subscribe(a, StreamKind::kTrsQ, 1);
  s.subscribe(b, StreamKind::kTrsQ, 2, false, true);
  s.subscribe(c, StreamKind::kTrsQ, 1);
  s.subscribe(d, StreamKind::kTrsQ, 1);
  const std::size_t held_with_four = s.account().held();
  EXPECT_TRUE(s.unsubscribe(a.id()));
  EXPECT_TRUE(s.unsubscribe(c.id()));
  ASSERT_FALSE(s.queue(message(4), true));
  ASSERT_EQ(take(s).size(), 1u);
  s.write_done();  // erases a's and c's subscriptions
  // Each of the two let go of at least its two frame slots.
  EXPECT_LE(s.account().held() + 2 * 2 * a.max_frame_bytes(StreamKind::kTrsQ), held_with_four);

  const auto pb = s.params(b.id());
  ASSERT_TRUE(pb);
  EXPECT_EQ(pb->kind, StreamKind::kTrsQ);
  EXPECT_EQ(pb->divisor, 2u);
  EXPECT_TRUE(pb->fill);
  EXPECT_FALSE(pb->udp);
  ASSERT_TRUE(s.params(d.id()));
  EXPECT_EQ(s.params(d.id())->divisor, 1u);
  EXPECT_FALSE(s.params(a.id()));
  EXPECT_FALSE(s.params(c.id()));
  EXPECT_EQ(s.subscribed_ids(), (std::vector<uint32_t>{b.id(), d.id()}));
  EXPECT_EQ(b.stream(StreamKind::kTrsQ).fill_subscribers.load(), 1u);

  fan_out(a, 2, 16, std::byte{1});
  fan_out(b, 2, 16, std::byte{2});
  fan_out(c, 2, 16, std::byte{3});
  fan_out(d, 2, 16, std::byte{4});
  s.offer_frames();
  auto batch = take(s);
  ASSERT_EQ(batch.size(), 2u);
  EXPECT_EQ(batch[0][0], std::byte{2});
  EXPECT_EQ(batch[1][0], std::byte{4});
  s.write_done();

  // Found by its avatar at its new place: the update reaches d, not b.
  EXPECT_EQ(s.subscribe(d, StreamKind::kTrsQ, 3), SubscriptionSet::Subscribed::kUpdated);
  EXPECT_EQ(s.params(d.id())->divisor, 3u);
  EXPECT_EQ(s.params(b.id())->divisor, 2u);
  EXPECT_TRUE(s.unsubscribe(d.id()));
  EXPECT_EQ(s.subscribed_ids(), (std::vector<uint32_t>{b.id()}));
  EXPECT_EQ(b.stream(StreamKind::kTrsQ).subscribers.load(), 1u);
  for (AvatarSim* gone : {&a, &c, &d}) EXPECT_EQ(gone->stream(StreamKind::kTrsQ).subscribers.load(), 0u);
}
