// The impairment simulator against its definition (netsim/impairment.h):
// parsing, exact delays, jitter bounds, seeded reproducibility, and the rates
// of loss, duplication and reordering within 5 binomial standard deviations.
#include <cmath>
#include <vector>

#include <gtest/gtest.h>

#include "netsim/impairment.h"

using namespace posecast::netsim;
using std::chrono::milliseconds;

namespace {

std::vector<std::byte> datagram(uint32_t id) {
  return {std::byte(id & 0xFF), std::byte(id >> 8 & 0xFF), std::byte(id >> 16 & 0xFF), std::byte(id >> 24)};
}

uint32_t id_of(const std::byte* b) {
  return uint32_t(b[0]) | uint32_t(b[1]) << 8 | uint32_t(b[2]) << 16 | uint32_t(b[3]) << 24;
}

// n trials at probability p: |count - np| <= 5 sigma.
void expect_rate(uint64_t count, uint64_t n, double p, const char* what) {
  const double sigma = std::sqrt(double(n) * p * (1 - p));
  EXPECT_NEAR(double(count), double(n) * p, 5 * sigma + 1) << what;
}

}  // namespace

TEST(Impairment, ParsesTheDocumentedForm) {
  auto s = parse_impairment("loss=5%,delay=80ms,jitter=20ms,reorder=1%,dup=0.5%");
  ASSERT_TRUE(s) << s.error();
  EXPECT_DOUBLE_EQ(s->loss, 0.05);
  EXPECT_EQ(s->delay, milliseconds(80));
  EXPECT_EQ(s->jitter, milliseconds(20));
  EXPECT_DOUBLE_EQ(s->reorder, 0.01);
  EXPECT_DOUBLE_EQ(s->duplicate, 0.005);
  EXPECT_EQ(s->seed, 1u);
  EXPECT_TRUE(s->active());
  auto t = parse_impairment("seed=7,delay=1.5s,loss=0.25,jitter=250us");
  ASSERT_TRUE(t);
  EXPECT_EQ(t->seed, 7u);
  EXPECT_EQ(t->delay, milliseconds(1500));
  EXPECT_EQ(t->jitter, Micros(250));
  EXPECT_DOUBLE_EQ(t->loss, 0.25);
  EXPECT_FALSE(parse_impairment("")->active());
  EXPECT_EQ(to_string(*s), "loss=5%,delay=80ms,jitter=20ms,reorder=1%,dup=0.5%,seed=1");
  for (const char* bad : {"loss=5", "loss=101%", "loss=-1%", "delay=80", "delay=11s", "jitter=xms", "drop=1%", "loss",
                          "loss=5%,", "seed=", "seed=-1", "outage=1s", "outage=1s+0s", "outage=1s+11s", "outage=+1s",
                          "outage=2h+1s"}) {
    auto r = parse_impairment(bad);
    EXPECT_FALSE(r) << bad;
  }
  EXPECT_NE(parse_impairment("loss=5%,delay=80").error().find("delay=80"), std::string::npos);
  auto o = parse_impairment("outage=2.5s+1s");
  ASSERT_TRUE(o) << o.error();
  EXPECT_EQ(o->outage_start, milliseconds(2500));
  EXPECT_EQ(o->outage_duration, milliseconds(1000));
  EXPECT_TRUE(o->active());
  EXPECT_EQ(to_string(*o), "loss=0%,delay=0ms,jitter=0ms,reorder=0%,dup=0%,outage=2500ms+1000ms,seed=1");
  EXPECT_EQ(parse_impairment(to_string(*o))->outage_start, o->outage_start);  // the text reads back
}

// The outage drops exactly what is put in during [start, start + duration),
// and the generator draws as it would without it: every other datagram meets
// the same fate as in the run without the outage.
TEST(Impairment, OutageDropsItsWindowExactlyAndLeavesTheRestOfTheSeededRun) {
  const ImpairmentSpec plain{.loss = 0.1, .seed = 5};
  ImpairmentSpec down = plain;
  down.outage_start = milliseconds(300);
  down.outage_duration = milliseconds(200);
  auto run = [](const ImpairmentSpec& s) {
    ImpairedLink link(s, 2000, 8);
    std::vector<uint32_t> got;
    std::byte out[8];
    for (uint32_t i = 0; i < 1000; ++i) {  // one a millisecond
      link.put(datagram(i), milliseconds(i));
      while (link.take(milliseconds(i), out)) got.push_back(id_of(out));
    }
    return std::pair(link.counters(), got);
  };
  const auto [pc, all] = run(plain);
  const auto [dc, some] = run(down);
  EXPECT_EQ(dc.outage, 200u);
  EXPECT_EQ(pc.outage, 0u);
  std::vector<uint32_t> want;  // plain's deliveries but for ids 300..499
  for (uint32_t id : all)
    if (id < 300 || id >= 500) want.push_back(id);
  EXPECT_EQ(some, want);
  EXPECT_LT(dc.lost, pc.lost);  // the window's losses count as outage
  EXPECT_EQ(dc.offered, 1000u);
}

TEST(Impairment, NoImpairmentIsFifoAndImmediate) {
  ImpairedLink link({}, 16, 8);
  for (uint32_t i = 0; i < 10; ++i) link.put(datagram(i), Micros(100));
  std::byte out[8];
  for (uint32_t i = 0; i < 10; ++i) {
    ASSERT_EQ(link.take(Micros(100), out), 4u);
    EXPECT_EQ(id_of(out), i);
  }
  EXPECT_EQ(link.take(Micros(100), out), 0u);
  EXPECT_EQ(link.counters().delivered, 10u);
}

TEST(Impairment, DelayIsExactAndJitterStaysWithinItsBounds) {
  ImpairedLink fixed({.delay = milliseconds(80)}, 4, 8);
  std::byte out[8];
  fixed.put(datagram(1), Micros(1000));
  EXPECT_EQ(fixed.next_due(), Micros(81000));
  EXPECT_EQ(fixed.take(Micros(80999), out), 0u);
  EXPECT_EQ(fixed.take(Micros(81000), out), 4u);

  ImpairedLink jittery({.delay = milliseconds(80), .jitter = milliseconds(20), .seed = 3}, 20000, 8);
  for (uint32_t i = 0; i < 10000; ++i) jittery.put(datagram(i), Micros(int64_t(i) * 1000));
  Micros last{0};
  std::size_t taken = 0, out_of_order = 0;
  uint32_t previous = 0;
  for (Micros t{0}; t < Micros(11'000'000); t += Micros(100)) {
    while (jittery.take(t, out)) {
      const uint32_t id = id_of(out);
      const Micros sent = Micros(int64_t(id) * 1000);
      // Taken within 100 us of due; due within [sent + 60 ms, sent + 100 ms].
      EXPECT_GE(t - sent, milliseconds(60));
      EXPECT_LE(t - sent, milliseconds(100) + Micros(100));
      EXPECT_GE(t, last);
      out_of_order += taken > 0 && id < previous;
      previous = id, last = t, ++taken;
    }
  }
  EXPECT_EQ(taken, 10000u);
  EXPECT_GT(out_of_order, 100u);  // 40 ms of jitter over 1 ms spacing reorders often
}

TEST(Impairment, RatesMatchTheirProbabilitiesAndSeedsReproduce) {
  const ImpairmentSpec spec{.loss = 0.05, .reorder = 0.01, .duplicate = 0.005, .delay = milliseconds(80), .seed = 11};
  auto run = [&](ImpairmentSpec s) {
    ImpairedLink link(s, 300000, 8);
    std::vector<uint32_t> order;
    std::byte out[8];
    for (uint32_t i = 0; i < 200000; ++i) link.put(datagram(i), Micros(int64_t(i) * 100));
    while (link.take(Micros::max() - Micros(1), out)) order.push_back(id_of(out));
    return std::pair(link.counters(), order);
  };
  const auto [c, order] = run(spec);
  EXPECT_EQ(c.offered, 200000u);
  expect_rate(c.lost, 200000, 0.05, "lost");
  const uint64_t kept = c.offered - c.lost;
  expect_rate(c.duplicated, kept, 0.005, "duplicated");
  expect_rate(c.reordered, kept + c.duplicated, 0.01, "reordered");
  EXPECT_EQ(c.delivered, kept + c.duplicated);
  EXPECT_EQ(c.overflowed, 0u);
  EXPECT_EQ(run(spec).second, order);  // same seed, same datagrams in the same order
  ImpairmentSpec other = spec;
  other.seed = 12;
  EXPECT_NE(run(other).second, order);
}

TEST(Impairment, FullQueueDropsAndCountsAndLongDatagramsAreCut) {
  ImpairedLink link({.delay = milliseconds(10)}, 2, 3);
  for (uint32_t i = 0; i < 5; ++i) link.put(datagram(i), Micros(0));
  EXPECT_EQ(link.queued(), 2u);
  EXPECT_EQ(link.counters().overflowed, 3u);
  std::byte out[8];
  EXPECT_EQ(link.take(milliseconds(10), out), 3u);  // 4 bytes in, max 3 kept
  EXPECT_EQ(link.take(milliseconds(10), out), 3u);
  EXPECT_EQ(link.take(milliseconds(10), out), 0u);
  link.put(datagram(9), milliseconds(10));  // slots are reused
  EXPECT_EQ(link.queued(), 1u);
}
