#pragma once
// AvatarList: the avatars the tick plays, as one immutable list that the I/O
// thread replaces whole (add_avatar, remove_avatar, reload: PROTOCOL.md §4).
// The tick loads the pointer once per tick and, when the tick is done, says
// which list it used; a replaced list, and the avatars only it held, are
// freed once the tick has said so for a newer list. The tick never
// allocates, locks or waits for this; the I/O thread never waits for the tick.
#include <atomic>
#include <cstdint>
#include <memory>
#include <vector>

#include "server/avatar_sim.h"

namespace posecast::server {

struct AvatarList {
  uint64_t epoch = 0;  // one more per publish
  std::vector<AvatarSim*> by_id;  // index = avatar id; nullptr: removed (ids are never reused)
};

class TickAvatars {
 public:
  explicit TickAvatars(std::vector<AvatarSim*> initial);
  TickAvatars(const TickAvatars&) = delete;
  TickAvatars& operator=(const TickAvatars&) = delete;
  ~TickAvatars();

  // Tick thread: the list for this tick, then, once the tick no longer uses it, done().
  const AvatarList& acquire() const { return *current_.load(std::memory_order_acquire); }
  void done(const AvatarList& used) { passed_epoch_.store(used.epoch, std::memory_order_release); }

  // I/O thread: the tick plays `by_id` from its next tick on; `retired` (the
  // avatars the new list no longer holds) are freed with the old list.
  void publish(std::vector<AvatarSim*> by_id, std::vector<std::unique_ptr<AvatarSim>> retired);
  // I/O thread: frees what the tick has passed. Cheap when there is nothing.
  void collect();
  std::size_t retired_lists() const { return retired_.size(); }

 private:
  struct Retired {
    uint64_t epoch;  // the list's: free once the tick has used a later one
    std::unique_ptr<const AvatarList> list;
    std::vector<std::unique_ptr<AvatarSim>> avatars;
  };
  std::unique_ptr<const AvatarList> owned_;  // what current_ points to
  std::atomic<const AvatarList*> current_;
  std::atomic<uint64_t> passed_epoch_{0};
  std::vector<Retired> retired_;
};

}  // namespace posecast::server
