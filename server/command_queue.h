#pragma once
// CommandQueue: avatar commands (set layers / fade / rate / pause / seek / lod)
// from the I/O thread to the tick thread. A fixed single-producer single-consumer ring of
// plain structs: no allocation, no lock; a full ring refuses the command.
#include <array>
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <optional>

#include "anim/clip.h"
#include "anim/limits.h"
#include "anim/root_motion.h"
#include "proto/control.h"

namespace posecast::server {

// One layer of a `set` request, resolved by the I/O thread: the clip to play
// (the avatar's additive version of it when additive) and its mask's index.
struct LayerCommand {
  const anim::Clip* clip = nullptr;
  int32_t clip_index = 0;
  float weight = 1;
  int16_t mask = -1;  // index into the avatar's masks; -1: every node
  bool additive = false;
};

class AvatarSim;

struct AvatarCommand {
  uint32_t avatar = 0;
  // The avatar it was built for: the tick drops it if `avatar` now names
  // another (reloaded) or none (removed).
  const AvatarSim* target = nullptr;
  // set_layers: play layers[0 .. layer_count) from now on, crossfading over
  // `fade` seconds (0: at once). A plain "clip" is one layer at weight 1.
  bool set_layers = false;
  uint8_t layer_count = 0;
  std::array<LayerCommand, anim::kMaxBlendLayers> layers{};
  double fade = 0;
  bool set_rate = false, set_paused = false, seek = false, set_root_motion = false;
  anim::RootMotionMode root_motion = anim::RootMotionMode::kOff;
  double rate = 1;
  double rate_ramp = 0;  // seconds from the current rate to `rate`
  bool paused = false;
  double seek_time = 0;
  // set_lod: the avatar's update-rate policy from now on: proto::kLodAuto
  // (the tick budget chooses) or a fixed rate 1, 2 or 4.
  bool set_lod = false;
  uint8_t lod = proto::kLodAuto;
};

class CommandQueue {
 public:
  static constexpr std::size_t kCapacity = 1024;
  static_assert((kCapacity & (kCapacity - 1)) == 0, "power of two");

  bool push(const AvatarCommand& c) {  // producer (I/O thread)
    const std::size_t head = head_.load(std::memory_order_relaxed);
    if (head - tail_.load(std::memory_order_acquire) == kCapacity) return false;
    ring_[head & (kCapacity - 1)] = c;
    head_.store(head + 1, std::memory_order_release);
    return true;
  }
  std::optional<AvatarCommand> pop() {  // consumer (tick thread)
    const std::size_t tail = tail_.load(std::memory_order_relaxed);
    if (tail == head_.load(std::memory_order_acquire)) return std::nullopt;
    AvatarCommand c = ring_[tail & (kCapacity - 1)];
    tail_.store(tail + 1, std::memory_order_release);
    return c;
  }

 private:
  std::array<AvatarCommand, kCapacity> ring_{};
  alignas(64) std::atomic<std::size_t> head_{0};
  alignas(64) std::atomic<std::size_t> tail_{0};
};

}  // namespace posecast::server
