#pragma once
// SlotPool: storage for objects of one size, in chunks of kSlotsPerChunk
// slots, each allocation the lowest free slot of the oldest chunk that has
// one. Objects made one after another (a scene's avatars, a fleet) so lie
// one after another in memory, in the order they were made, whatever else
// is allocated between them: for AvatarSim, the order the tick runs them
// (by id), so that a tick streams its avatars' state (BENCHMARKS.md "Avatar
// state contiguous"). Freed slots are taken again first, so after removes
// and reloads (whose new avatar is made while the old one lives) later ids
// fill earlier holes. A chunk is given back once its last object is.
//
// Thread-safe (one mutex): AvatarSims are made and freed on the I/O thread
// (tests make them on others), never by the tick.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <mutex>
#include <vector>

namespace posecast::server {

class SlotPool {
 public:
  static constexpr std::size_t kSlotsPerChunk = 64;  // one bit each in a chunk's free mask

  // slot_bytes: the objects' size; align: their alignment, a power of two
  // (std::bad_alloc otherwise). Each slot starts on a multiple of it.
  SlotPool(std::size_t slot_bytes, std::size_t align);
  SlotPool(const SlotPool&) = delete;
  SlotPool& operator=(const SlotPool&) = delete;
  ~SlotPool();

  // Storage for one object (throws std::bad_alloc as operator new does).
  void* allocate();
  // p from allocate() of this pool; anything else (nullptr, another
  // pointer) frees nothing.
  void release(void* p) noexcept;
  // Chunks held, and slots given out (for tests).
  std::size_t chunk_count() const;
  std::size_t slots_in_use() const;

 private:
  struct AlignedDelete {
    std::align_val_t align;
    void operator()(std::byte* p) const { ::operator delete[](p, align); }
  };
  struct Chunk {
    std::unique_ptr<std::byte[], AlignedDelete> storage;  // kSlotsPerChunk slots
    uint64_t free = ~uint64_t{0};                         // bit k: slot k is free
  };
  std::align_val_t align_{};
  std::size_t slot_bytes_ = 0;
  mutable std::mutex mutex_;
  std::vector<Chunk> chunks_;  // oldest first
};

}  // namespace posecast::server
