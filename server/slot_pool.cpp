#include "server/slot_pool.h"

#include <algorithm>
#include <bit>
#include <new>

namespace posecast::server {

namespace {

std::size_t checked_alignment(std::size_t align) {
  if (align == 0 || (align & (align - 1)) != 0) throw std::bad_alloc();
  return align;
}

}  // namespace

SlotPool::SlotPool(std::size_t slot_bytes, std::size_t align) {
  align_ = std::align_val_t(checked_alignment(align));
  slot_bytes_ = (std::max<std::size_t>(slot_bytes, 1) + align - 1) / align * align;
}

SlotPool::~SlotPool() = default;

void* SlotPool::allocate() {
  const std::lock_guard lock(mutex_);
  auto it = std::find_if(chunks_.begin(), chunks_.end(), [](const Chunk& c) { return c.free != 0; });
  if (it == chunks_.end()) {
    Chunk fresh{.storage = {static_cast<std::byte*>(::operator new[](slot_bytes_ * kSlotsPerChunk, align_)),
                            AlignedDelete{align_}}};
    it = chunks_.insert(it, std::move(fresh));
  }
  const int slot = std::countr_zero(it->free);
  it->free &= ~(uint64_t{1} << slot);
  return it->storage.get() + std::size_t(slot) * slot_bytes_;
}

void SlotPool::release(void* p) noexcept {
  if (p == nullptr) return;
  const auto address = reinterpret_cast<std::uintptr_t>(p);
  const std::lock_guard lock(mutex_);
  for (auto it = chunks_.begin(); it != chunks_.end(); ++it) {
    const std::uintptr_t offset = address - reinterpret_cast<std::uintptr_t>(it->storage.get());  // wraps below it
    if (offset >= slot_bytes_ * kSlotsPerChunk) continue;
    if (offset % slot_bytes_ != 0) return;  // inside a slot: not what allocate() gave
    it->free |= uint64_t{1} << (offset / slot_bytes_);
    if (it->free == ~uint64_t{0}) chunks_.erase(it);
    return;
  }
}

std::size_t SlotPool::chunk_count() const {
  const std::lock_guard lock(mutex_);
  return chunks_.size();
}

std::size_t SlotPool::slots_in_use() const {
  const std::lock_guard lock(mutex_);
  std::size_t n = 0;
  for (const Chunk& c : chunks_) n += std::size_t(std::popcount(~c.free));
  return n;
}

}  // namespace posecast::server
