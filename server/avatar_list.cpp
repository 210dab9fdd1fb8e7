#include "server/avatar_list.h"

#include <algorithm>

namespace posecast::server {

TickAvatars::TickAvatars(std::vector<AvatarSim*> initial)
    : owned_(std::make_unique<const AvatarList>(AvatarList{0, std::move(initial)})), current_(owned_.get()) {}

// The tick thread has been joined (ServerApp stops it first): everything goes.
TickAvatars::~TickAvatars() = default;

void TickAvatars::publish(std::vector<AvatarSim*> by_id, std::vector<std::unique_ptr<AvatarSim>> retired) {
  auto next = std::make_unique<const AvatarList>(AvatarList{owned_->epoch + 1, std::move(by_id)});
  current_.store(next.get(), std::memory_order_release);
  retired_.push_back({owned_->epoch, std::move(owned_), std::move(retired)});
  owned_ = std::move(next);
}

void TickAvatars::collect() {
  if (retired_.empty()) return;
  // The tick said it finished with a list of this epoch, loaded after every
  // publish up to it: lists (and avatars) retired before that are unreachable.
  const uint64_t passed = passed_epoch_.load(std::memory_order_acquire);
  std::erase_if(retired_, [passed](const Retired& r) { return r.epoch < passed; });
}

}  // namespace posecast::server
