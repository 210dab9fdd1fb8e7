#include "server/shared_frame.h"

#include <cstring>

namespace posecast::server {

void FrameRef::release(SharedFrame* f) { f->owner_->release(f); }

const SharedFrame& SharedFrames::take(const PoseStream::Slot& slot) {
  std::unique_ptr<SharedFrame> frame;
  if (!spare_.empty()) {
    frame = std::move(spare_.back());
    spare_.pop_back();
  } else {
    frame.reset(new SharedFrame(*this, capacity_));
    ++allocated_;
  }
  std::memcpy(frame->data_.get(), slot.bytes.get(), slot.size);
  frame->size_ = slot.size;
  frame->sequence_ = slot.sequence;
  frame->interpolated_ = slot.interpolated;
  // From here the frame is owned by its references, the first of them latest_.
  latest_ = FrameRef(*frame.release());
  return *latest_;
}

void SharedFrames::release(SharedFrame* f) {
  if (spare_.size() < kMaxSpareFrames) {
    spare_.emplace_back(f);  // reserved: no allocation
    return;
  }
  delete f;
  --allocated_;
}

}  // namespace posecast::server
