#pragma once
// LivePoseSource: a pose that arrives from outside (a VMC sender) instead of
// a clip, handed from the I/O thread to the tick thread the way PoseStream
// hands frames the other way: a triple buffer of preallocated slots, one
// atomic exchange per side, neither side waits or allocates. The I/O thread
// fills back() and publishes; the tick takes the newest slot, if any is new.
// Owned by the input (VmcInput) for as long as the server runs; the avatar
// holds a pointer to it.
#include <array>
#include <atomic>
#include <cstdint>
#include <vector>

#include "anim/math.h"
#include "vmc/bone_map.h"

namespace posecast::server {

// A live pose older than this is stale: the avatar holds it and says so.
inline constexpr int64_t kLiveStaleNs = 1'000'000'000;

struct LivePose {
  anim::Transform root;                // glTF space, the product of the nodes above Hips
  std::vector<anim::Transform> bones;  // per rig bone, glTF space, local
  std::vector<uint8_t> received;       // per rig bone: 1 once a sender has sent it
  int64_t received_ns = 0;             // steady clock, when the newest part came
};

enum class LiveState : uint8_t { kClip = 0, kWaiting, kLive, kStale };
const char* to_string(LiveState s);

class LivePoseSource {
 public:
  explicit LivePoseSource(vmc::VmcRig rig);
  LivePoseSource(const LivePoseSource&) = delete;
  LivePoseSource& operator=(const LivePoseSource&) = delete;

  const vmc::VmcRig& rig() const { return rig_; }
  // I/O thread.
  LivePose& back() { return slots_[back_]; }
  void publish();
  // Tick thread: the newest published pose, or nullptr if nothing new.
  const LivePose* take_latest();

 private:
  static constexpr uint32_t kNewFlag = 0x4;
  const vmc::VmcRig rig_;
  std::array<LivePose, 3> slots_;
  uint32_t back_ = 0, front_ = 1;
  std::atomic<uint32_t> middle_{2};
};

}  // namespace posecast::server
