#include "server/pose_stream.h"

namespace posecast::server {

void PoseStream::enable(std::size_t max_frame_bytes) {
  if (enabled()) return;
  capacity_ = max_frame_bytes;
  for (Slot& s : slots_) s.bytes = std::make_unique<std::byte[]>(max_frame_bytes);
  enabled_.store(true, std::memory_order_release);
}

void PoseStream::publish(std::size_t size, uint32_t sequence, bool interpolated) {
  slots_[back_].size = size;
  slots_[back_].sequence = sequence;
  slots_[back_].interpolated = interpolated;
  // acq_rel: the slot's bytes happen-before the reader's acquire of it, and we
  // get back a slot the reader has released.
  back_ = middle_.exchange(back_ | kNewFlag, std::memory_order_acq_rel) & ~kNewFlag;
}

const PoseStream::Slot* PoseStream::take_latest() {
  if (!enabled() || !(middle_.load(std::memory_order_relaxed) & kNewFlag)) return nullptr;
  front_ = middle_.exchange(front_, std::memory_order_acq_rel) & ~kNewFlag;
  return &slots_[front_];
}

}  // namespace posecast::server
