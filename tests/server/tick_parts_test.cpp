// The tick's lock-free parts and its histogram, each against a simple
// reference: the PoseStream triple buffer never hands out a torn or stale
// frame under two threads; the CommandQueue keeps order and refuses when
// full; Histogram percentiles agree with a sorted array within a bucket.
#include <algorithm>
#include <atomic>
#include <chrono>
#include <cstdio>
#include <cstdlib>
#include <cstring>
#include <random>
#include <thread>

#include <gtest/gtest.h>

#include "server/command_queue.h"
#include "server/histogram.h"
#include "server/pose_stream.h"
#include "server/tick_loop.h"

using namespace posecast::server;

TEST(PoseStream, TwoThreadsNeverSeeATornOrOlderFrame) {
  PoseStream s;
  constexpr std::size_t kBytes = 4096;
  s.enable(kBytes);
  s.subscribers = 1;
  constexpr uint32_t kFrames = 200000;
  std::thread writer([&] {
    for (uint32_t seq = 1; seq <= kFrames; ++seq) {
      std::span<std::byte> b = s.back_buffer();
      const std::size_t size = 64 + seq % (kBytes - 64);
      for (std::size_t i = 0; i < size; ++i) b[i] = std::byte(uint8_t(seq + i));  // content tied to seq
      s.publish(size, seq);
    }
  });
  uint32_t last = 0, taken = 0;
  while (last < kFrames) {
    const PoseStream::Slot* slot = s.take_latest();
    if (!slot) continue;
    ASSERT_GT(slot->sequence, last) << "a frame older than, or the same as, the last one";
    ASSERT_EQ(slot->size, 64 + slot->sequence % (kBytes - 64));
    for (std::size_t i = 0; i < slot->size; ++i)
      ASSERT_EQ(slot->bytes[i], std::byte(uint8_t(slot->sequence + i))) << "torn frame " << slot->sequence;
    last = slot->sequence;
    ++taken;
  }
  writer.join();
  EXPECT_GT(taken, 0u);
  EXPECT_EQ(s.take_latest(), nullptr);  // nothing new after the last one was taken
}

TEST(CommandQueue, KeepsOrderAndRefusesWhenFull) {
  auto q = std::make_unique<CommandQueue>();
  for (uint32_t i = 0; i < CommandQueue::kCapacity; ++i) ASSERT_TRUE(q->push({.avatar = i}));
  EXPECT_FALSE(q->push({.avatar = 9999}));
  for (uint32_t i = 0; i < CommandQueue::kCapacity; ++i) ASSERT_EQ(q->pop()->avatar, i);
  EXPECT_FALSE(q->pop().has_value());
  // Producer and consumer on two threads: every command arrives once, in order.
  std::thread producer([&] {
    for (uint32_t i = 0; i < 100000; ++i)
      while (!q->push({.avatar = i})) std::this_thread::yield();
  });
  for (uint32_t expected = 0; expected < 100000;) {
    if (auto c = q->pop()) {
      ASSERT_EQ(c->avatar, expected++);
    }
  }
  producer.join();
}

TEST(Histogram, PercentilesWithinOneBucketOfSorted) {
  std::mt19937 rng(3);
  std::lognormal_distribution<double> d(6, 1.5);  // microseconds, long tail
  Histogram h;
  std::vector<uint64_t> values;
  for (int i = 0; i < 50000; ++i) {
    const auto v = uint64_t(d(rng));
    values.push_back(v);
    h.add(v);
  }
  std::sort(values.begin(), values.end());
  for (double p : {0.5, 0.9, 0.99, 0.999}) {
    const uint64_t exact = values[std::size_t(p * double(values.size() - 1))];
    const uint64_t got = h.percentile(p);
    EXPECT_GE(got, exact) << p;                          // the bucket's upper edge
    EXPECT_LE(double(got), double(exact) * 1.07 + 1) << p;  // 16 sub-buckets per octave: <= 6.25 % wide
  }
  EXPECT_EQ(h.max(), values.back());
  EXPECT_EQ(h.total(), values.size());
  for (uint64_t v : {0ull, 1ull, 63ull, 64ull, 65ull, 1000ull, 123456ull})
    EXPECT_GE(Histogram::upper_edge(Histogram::bucket(v)), v) << v;
}

// Defect: stop() used to post a timer cancel; when the tick's wait had already
// completed (its handler queued), the cancel found nothing, the handler
// rescheduled and join() waited forever. Stopping at every phase of the period
// many times must always return; a hang aborts the test with a message.
TEST(TickLoop, StopAlwaysReturnsWhateverThePhaseOfTheTick) {
  TickAvatars avatars({});
  CommandQueue commands;
  TickNotifier notifier;
  ServerStats stats;
  std::mt19937 rng(7);
  std::uniform_int_distribution<int> delay_us(0, 9000);
  constexpr int kCycles = 400;
  for (int i = 0; i < kCycles; ++i) {
    TickLoop tick(avatars, commands, notifier, stats, 240, 1.0);
    tick.start();
    std::this_thread::sleep_for(std::chrono::microseconds(delay_us(rng)));
    std::atomic<bool> stopped{false};
    std::thread watchdog([&] {
      for (int ms = 0; ms < 2000 && !stopped; ++ms) std::this_thread::sleep_for(std::chrono::milliseconds(1));
      if (!stopped) {
        std::fprintf(stderr, "TickLoop::stop() hung in cycle %d\n", i);
        std::abort();
      }
    });
    tick.stop();
    stopped = true;
    watchdog.join();
  }
  EXPECT_GT(stats.ticks.load(), 0u);
}
