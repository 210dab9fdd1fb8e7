#pragma once
// ThreadTeam: a fixed team of threads that runs one job split into parts,
// once per round, and returns when every part is done (a fork-join). Part 0
// runs on the calling thread; parts 1 .. N-1 on threads created by start(),
// which sleep on a futex between rounds. A round costs one release (an
// atomic increment and a wake) and one join (a count down): no lock, no
// allocation, no logging, so the tick (TickWorkers) and the fan-out's
// socket writes (SessionRegistry) may run one every period.
//
// Everything the caller wrote before run() happens-before every part, and
// every part's writes happen-before run() returns.
#include <atomic>
#include <cstddef>
#include <cstdint>
#include <span>
#include <string>
#include <thread>
#include <vector>

namespace posecast::server {

// The calling thread runs only on `cpu` from now on; false if the system
// refused (a CPU outside the process's cpuset): it then stays where the
// scheduler puts it, which is slower, not wrong.
bool pin_this_thread(int cpu);

class ThreadTeam {
 public:
  // threads: at least 1 (1: every part on the caller, no thread is
  // created). Thread k is named name_prefix followed by k (pthread's 15
  // characters: the callers' limits keep it within them).
  ThreadTeam(int threads, std::string name_prefix);
  ThreadTeam(const ThreadTeam&) = delete;
  ThreadTeam& operator=(const ThreadTeam&) = delete;
  ~ThreadTeam() { stop(); }

  // Creates and names the threads. Once; a team that could not create all
  // of them (the exception is passed on) keeps none. With `cpus`, thread k
  // runs only on cpus[k % cpus.size()] (pin_this_thread).
  void start(std::span<const int> cpus = {});
  // Not during run(): the threads exit and are joined. Idempotent; a
  // stopped team does not start again.
  void stop();
  int size() const { return size_; }

  // part(k) for every k in 0 .. size() - 1, part 0 on the caller; returns
  // once all are done. One caller at a time. Without the threads (before
  // start(), after stop()) every part runs on the caller, one after another.
  template <typename Part>
  void run(Part& part) {
    run_erased(+[](void* p, std::size_t k) { (*static_cast<Part*>(p))(k); }, &part);
  }

 private:
  using PartFn = void (*)(void*, std::size_t);
  void run_erased(PartFn fn, void* part);
  void serve(std::size_t k);

  int size_;
  std::string name_prefix_;
  std::vector<std::thread> threads_;
  PartFn fn_ = nullptr;  // this round's, read by the threads after the release
  void* part_ = nullptr;
  // The release: one more per round (and one at stop). 32 bits, so that
  // wait/notify are a plain futex on it (libstdc++ waits on other sizes
  // through a shared proxy).
  std::atomic<uint32_t> generation_{0};
  std::atomic<uint32_t> pending_{0};  // parts 1 .. N-1 not yet done with this round
  std::atomic<bool> stopping_{false};
};

}  // namespace posecast::server
