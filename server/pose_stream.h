#pragma once
// PoseStream: the encoded frames of one (avatar, encoding, space), handed from
// the tick thread to the I/O thread without locks or allocation: a triple
// buffer. The tick writes the back slot and publishes it with one atomic
// exchange; the I/O thread takes the newest published slot with another.
// Neither side ever waits, and a slow I/O thread only ever sees the latest
// frame (older ones are skipped, and the subscribers count them as drops).
#include <algorithm>
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <memory>
#include <span>
#include <utility>

#include "anim/prefetch.h"
#include "proto/wire.h"

namespace posecast::server {

class PoseStream {
 public:
  struct Slot {
    std::unique_ptr<std::byte[]> bytes;
    std::size_t size = 0;
    uint32_t sequence = 0;
    // A fill frame (PROTOCOL.md §6 "Interpolated frames"): only subscribers
    // that asked for fill take it.
    bool interpolated = false;
  };

  PoseStream() = default;
  PoseStream(const PoseStream&) = delete;
  PoseStream& operator=(const PoseStream&) = delete;

  // I/O thread, before the first subscriber: allocates the three slots and
  // makes the stream visible to the tick thread (an avatar's streams through
  // AvatarSim::enable_stream, which also tells the tick to encode it).
  void enable(std::size_t max_frame_bytes);
  bool enabled() const { return enabled_.load(std::memory_order_acquire); }

  // Tick thread: the slot to encode into, then publish it.
  std::span<std::byte> back_buffer() { return {slots_[back_].bytes.get(), capacity_}; }
  void publish(std::size_t size, uint32_t sequence, bool interpolated = false);
  // Starts fetching the first lines of back_buffer() for the encode that
  // writes them soon (the hardware streams the rest of a long frame).
  void prefetch_back_buffer() const {
    anim::prefetch_lines<anim::PrefetchFor::kWrite>(slots_[back_].bytes.get(), std::min(capacity_, kPrefetchBytes));
  }

  // I/O thread: the newest published frame, or nullptr if nothing new since
  // the last call. Valid until the next call.
  const Slot* take_latest();

  // Subscribers of this stream; the tick encodes only while it is above zero.
  std::atomic<uint32_t> subscribers{0};
  // Those of them that take fill frames (AvatarSim::subscribe_fill): the tick
  // interpolates the skipped ticks of a reduced level of detail for them.
  std::atomic<uint32_t> fill_subscribers{0};

 private:
  static constexpr uint32_t kNewFlag = 0x4;
  static constexpr std::size_t kPrefetchBytes = 8 * anim::kCacheLineBytes;
  std::array<Slot, 3> slots_;
  std::size_t capacity_ = 0;
  uint32_t back_ = 0;                      // tick thread
  uint32_t front_ = 1;                     // I/O thread
  std::atomic<uint32_t> middle_{2};        // index | kNewFlag when unread
  std::atomic<bool> enabled_{false};
};

// One count of a stream's subscribers (or of its fill subscribers), held for
// as long as this lives: a subscription that ends by any path (unsubscribe,
// a close, an error while replying) stops costing the tick its encode.
// Move-only.
class StreamSubscriber {
 public:
  StreamSubscriber() = default;
  explicit StreamSubscriber(PoseStream& s) : StreamSubscriber(s.subscribers) {}
  explicit StreamSubscriber(std::atomic<uint32_t>& count) : count_(&count) { count.fetch_add(1, std::memory_order_relaxed); }
  StreamSubscriber(StreamSubscriber&& o) noexcept : count_(std::exchange(o.count_, nullptr)) {}
  StreamSubscriber& operator=(StreamSubscriber&& o) noexcept {
    if (this != &o) reset(), count_ = std::exchange(o.count_, nullptr);
    return *this;
  }
  ~StreamSubscriber() { reset(); }
  void reset() {
    if (count_) count_->fetch_sub(1, std::memory_order_relaxed);
    count_ = nullptr;
  }
  bool active() const { return count_ != nullptr; }

 private:
  std::atomic<uint32_t>* count_ = nullptr;
};

}  // namespace posecast::server
