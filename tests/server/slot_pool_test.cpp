// SlotPool hands out the lowest free slot of the oldest chunk that has one:
// objects made one after another lie one slot apart, in the order made,
// whatever is allocated between them; a freed slot is the next one taken;
// a chunk goes back with its last object. AvatarSim takes its storage there.
#include <algorithm>
#include <cstdint>
#include <memory>
#include <new>
#include <string>
#include <thread>
#include <vector>

#include <gtest/gtest.h>

#include "server/avatar_sim.h"
#include "server/scene.h"
#include "server/slot_pool.h"

using namespace posecast;
using namespace posecast::server;

namespace {

constexpr std::size_t kPerChunk = SlotPool::kSlotsPerChunk;

std::uintptr_t address(const void* p) { return reinterpret_cast<std::uintptr_t>(p); }

TEST(SlotPool, ObjectsMadeOneAfterAnotherLieOneSlotApartInTheOrderMade) {
  SlotPool pool(100, 8);  // slots of 104 bytes: 100 rounded up to the alignment
  std::vector<void*> slots;
  std::vector<std::unique_ptr<std::string>> between;  // other allocations in between
  for (std::size_t i = 0; i < 2 * kPerChunk + 1; ++i) {
    slots.push_back(pool.allocate());
    between.push_back(std::make_unique<std::string>(200, 'x'));
  }
  for (std::size_t i = 0; i + 1 < slots.size(); ++i) {
    if ((i + 1) % kPerChunk == 0) continue;  // the next chunk may lie anywhere
    EXPECT_EQ(address(slots[i + 1]) - address(slots[i]), 104u) << i;
  }
  for (void* p : slots) EXPECT_EQ(address(p) % 8, 0u);
  EXPECT_EQ(pool.chunk_count(), 3u);
  EXPECT_EQ(pool.slots_in_use(), 2 * kPerChunk + 1);
  for (void* p : slots) pool.release(p);
}

TEST(SlotPool, AFreedSlotIsTheNextTakenLowestFirst) {
  SlotPool pool(64, 16);
  std::vector<void*> slots;
  for (std::size_t i = 0; i < kPerChunk + 3; ++i) slots.push_back(pool.allocate());
  pool.release(slots[kPerChunk + 1]);  // in the second chunk
  pool.release(slots[9]);
  pool.release(slots[5]);
  // The oldest chunk's lowest free slot first, then its next, then the second chunk's.
  EXPECT_EQ(pool.allocate(), slots[5]);
  EXPECT_EQ(pool.allocate(), slots[9]);
  EXPECT_EQ(pool.allocate(), slots[kPerChunk + 1]);
  EXPECT_EQ(pool.slots_in_use(), kPerChunk + 3);
  for (void* p : slots) pool.release(p);
  EXPECT_EQ(pool.slots_in_use(), 0u);
}

TEST(SlotPool, AChunkGoesBackWithItsLastObject) {
  SlotPool pool(32, 8);
  std::vector<void*> slots;
  for (std::size_t i = 0; i < kPerChunk + 1; ++i) slots.push_back(pool.allocate());
  EXPECT_EQ(pool.chunk_count(), 2u);
  pool.release(slots.back());  // the second chunk's only object
  slots.pop_back();
  EXPECT_EQ(pool.chunk_count(), 1u);
  for (void* p : slots) pool.release(p);
  EXPECT_EQ(pool.chunk_count(), 0u);
}

// A pointer that is not the start of a slot frees nothing.
TEST(SlotPool, WhatIsNotASlotsStartFreesNothing) {
  SlotPool pool(32, 8);
  void* a = pool.allocate();
  void* b = pool.allocate();
  pool.release(nullptr);  // as operator delete(nullptr)
  int elsewhere = 0;
  pool.release(&elsewhere);
  pool.release(static_cast<std::byte*>(b) + 8);  // inside b
  EXPECT_EQ(pool.slots_in_use(), 2u);
  EXPECT_NE(pool.allocate(), b);  // b is still given out
  EXPECT_EQ(pool.slots_in_use(), 3u);
  pool.release(a);
  pool.release(b);
  EXPECT_EQ(pool.slots_in_use(), 1u);
}

// Slots of a line-aligned type start on a line, one rounded-up size apart.
TEST(SlotPool, SlotsKeepTheirAlignment) {
  SlotPool pool(100, 64);
  std::vector<void*> slots;
  for (std::size_t i = 0; i < kPerChunk + 2; ++i) slots.push_back(pool.allocate());
  for (std::size_t i = 0; i < slots.size(); ++i) {
    EXPECT_EQ(address(slots[i]) % 64, 0u) << i;
    if (i + 1 < kPerChunk) {
      EXPECT_EQ(address(slots[i + 1]) - address(slots[i]), 128u) << i;
    }
  }
  for (void* p : slots) pool.release(p);
  EXPECT_THROW(SlotPool(64, 0), std::bad_alloc);
  EXPECT_THROW(SlotPool(64, 24), std::bad_alloc);  // not a power of two
}

// Several threads make and free at once (the I/O thread, the scene editor's
// worker): every slot given out is a different one.
TEST(SlotPool, ThreadsTakeDifferentSlots) {
  SlotPool pool(48, 8);
  constexpr int kThreads = 4, kEach = 300;
  std::vector<std::vector<void*>> taken(kThreads);
  std::vector<std::thread> threads;
  for (int t = 0; t < kThreads; ++t)
    threads.emplace_back([&pool, &mine = taken[std::size_t(t)]] {
      for (int i = 0; i < kEach; ++i) {
        mine.push_back(pool.allocate());
        if (i % 3 == 2) pool.release(mine[mine.size() - 2]), mine.erase(mine.end() - 2);
      }
    });
  for (std::thread& t : threads) t.join();
  std::vector<std::uintptr_t> all;
  for (const auto& mine : taken)
    for (void* p : mine) all.push_back(address(p));
  std::sort(all.begin(), all.end());
  EXPECT_EQ(std::adjacent_find(all.begin(), all.end()), all.end());
  EXPECT_EQ(pool.slots_in_use(), all.size());
  for (const auto& mine : taken)
    for (void* p : mine) pool.release(p);
  EXPECT_EQ(pool.chunk_count(), 0u);
}

// A fleet of avatars made one after another, with their files' state and
// everything else allocated in between: their tick state is one array in id
// order, one AvatarSim apart, and goes back to the pool with them.
TEST(AvatarSimStorage, AFleetsTickStateIsOneArrayInTheOrderMade) {
  const std::vector<LoadedAvatar> demo = *load_scene(demo_scene(1));
  const std::size_t before = AvatarSim::pool().slots_in_use();
  std::vector<std::unique_ptr<AvatarSim>> fleet;
  for (uint32_t id = 0; id < 2 * kPerChunk; ++id) fleet.push_back(std::make_unique<AvatarSim>(id, demo[0]));
  EXPECT_EQ(AvatarSim::pool().slots_in_use(), before + fleet.size());
  std::size_t adjacent = 0;
  for (std::size_t i = 0; i + 1 < fleet.size(); ++i)
    adjacent += address(fleet[i + 1].get()) - address(fleet[i].get()) == sizeof(AvatarSim);
  // Each starts a cache line, whose bytes the tick only reads.
  for (const auto& a : fleet) EXPECT_EQ(address(a.get()) % 64, 0u);
  // Every pair but where a chunk ends (and where the one avatar made before
  // this test, if any, moved the boundary).
  EXPECT_GE(adjacent, fleet.size() - 3);
  fleet.clear();
  EXPECT_EQ(AvatarSim::pool().slots_in_use(), before);
}

}  // namespace
