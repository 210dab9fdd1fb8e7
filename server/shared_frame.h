#pragma once
// One stream's encoded frame as the I/O thread holds it after a fan-out,
// shared by every subscription it is sent to. The fan-out copies each
// stream's newest frame out of the tick's triple buffer once
// (SharedFrames::take); a subscription then holds a counted reference
// (FrameRef) while the frame waits and while its write is in flight, instead
// of a copy of its own. A fan-out to N subscribers of a stream so writes one
// frame, not N (BENCHMARKS.md, "The fan-out against a bare epoll + writev
// server").
//
// I/O thread only: the counts are plain integers.
// Lifetime: a frame belongs to its SharedFrames, which a subscription keeps
// alive (std::shared_ptr) for as long as it may hold one of its frames, so a
// frame in a write in flight outlives the removal of its avatar.
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <utility>
#include <vector>

#include "server/pose_stream.h"

namespace posecast::server {

class SharedFrames;

class SharedFrame {
 public:
  std::span<const std::byte> bytes() const { return {data_.get(), size_}; }
  uint32_t sequence() const { return sequence_; }
  bool interpolated() const { return interpolated_; }

 private:
  friend class SharedFrames;
  friend class FrameRef;
  SharedFrame(SharedFrames& owner, std::size_t capacity)
      : owner_(&owner), data_(std::make_unique<std::byte[]>(capacity)) {}
  SharedFrames* owner_;
  std::unique_ptr<std::byte[]> data_;
  std::size_t size_ = 0;
  uint32_t sequence_ = 0;
  bool interpolated_ = false;
  uint32_t refs_ = 0;
};

// A counted reference to a SharedFrame; move-only. The last one to go hands
// the frame back to its SharedFrames.
class FrameRef {
 public:
  FrameRef() = default;
  explicit FrameRef(const SharedFrame& f) : frame_(const_cast<SharedFrame*>(&f)) { ++frame_->refs_; }
  FrameRef(FrameRef&& o) noexcept : frame_(std::exchange(o.frame_, nullptr)) {}
  FrameRef& operator=(FrameRef&& o) noexcept {
    if (this != &o) reset(), frame_ = std::exchange(o.frame_, nullptr);
    return *this;
  }
  FrameRef(const FrameRef&) = delete;
  FrameRef& operator=(const FrameRef&) = delete;
  ~FrameRef() { reset(); }
  void reset() {  // inline: the fan-out lets go of two references per subscription per tick
    if (frame_ != nullptr && --frame_->refs_ == 0) release(frame_);
    frame_ = nullptr;
  }
  explicit operator bool() const { return frame_ != nullptr; }
  const SharedFrame* operator->() const { return frame_; }
  const SharedFrame& operator*() const { return *frame_; }

 private:
  static void release(SharedFrame* f);
  SharedFrame* frame_ = nullptr;
};

// The frames of one stream of one avatar on the I/O side. The newest is held
// until the next take (it is the avatar's io_latest for the round), or while
// the stream has no subscribers, until the avatar goes; the others live
// while a subscription references them. A take reuses a frame no one holds,
// and allocates only when every frame is held: in steady state there are
// three (the newest, the one in flight, a spare). A burst of slow peers can
// hold more; beyond kMaxSpareFrames, frames let go are freed. The newest and
// the spares are the avatar's, like its triple buffer, and no client's:
// MemoryBudget charges a subscription the two frames it may hold.
class SharedFrames {
 public:
  static constexpr std::size_t kMaxSpareFrames = 4;

  explicit SharedFrames(std::size_t frame_capacity) : capacity_(frame_capacity) { spare_.reserve(kMaxSpareFrames); }
  SharedFrames(const SharedFrames&) = delete;
  SharedFrames& operator=(const SharedFrames&) = delete;
  ~SharedFrames() { latest_.reset(); }  // every other reference went first (see Lifetime above)

  // Copies the tick's frame and makes it the newest. `slot.size` is at most
  // the capacity: both are the avatar's max_frame_bytes for the stream.
  const SharedFrame& take(const PoseStream::Slot& slot);

  // Frames allocated now (held and spare).
  std::size_t allocated() const { return allocated_; }

 private:
  friend class FrameRef;
  void release(SharedFrame* f);

  std::size_t capacity_;
  std::size_t allocated_ = 0;
  std::vector<std::unique_ptr<SharedFrame>> spare_;
  FrameRef latest_;
};

}  // namespace posecast::server
