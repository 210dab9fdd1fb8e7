#include "server/live_pose.h"

namespace posecast::server {

const char* to_string(LiveState s) {
  switch (s) {
    case LiveState::kClip: return "clip";
    case LiveState::kWaiting: return "waiting";
    case LiveState::kLive: return "live";
    case LiveState::kStale: return "stale";
  }
  return "?";
}

LivePoseSource::LivePoseSource(vmc::VmcRig rig) : rig_(std::move(rig)) {
  for (LivePose& p : slots_) {
    p.bones.resize(rig_.bones.size());
    p.received.resize(rig_.bones.size(), 0);
  }
}

void LivePoseSource::publish() {
  // acq_rel: the slot's contents happen-before the reader's acquire of it.
  back_ = middle_.exchange(back_ | kNewFlag, std::memory_order_acq_rel) & ~kNewFlag;
}

const LivePose* LivePoseSource::take_latest() {
  if (!(middle_.load(std::memory_order_relaxed) & kNewFlag)) return nullptr;
  front_ = middle_.exchange(front_, std::memory_order_acq_rel) & ~kNewFlag;
  return &slots_[front_];
}

}  // namespace posecast::server
