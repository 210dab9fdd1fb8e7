#include "server/thread_team.h"

#include <pthread.h>
#include <sched.h>

#include <algorithm>

#include <fmt/format.h>

namespace posecast::server {

bool pin_this_thread(int cpu) {
  cpu_set_t set;
  CPU_ZERO(&set);
  if (cpu < 0 || cpu >= CPU_SETSIZE) return false;
  CPU_SET(cpu, &set);
  return ::pthread_setaffinity_np(::pthread_self(), sizeof set, &set) == 0;
}

ThreadTeam::ThreadTeam(int threads, std::string name_prefix)
    : size_(std::max(threads, 1)), name_prefix_(std::move(name_prefix)) {}

void ThreadTeam::start(std::span<const int> cpus) {
  if (!threads_.empty() || stopping_.load(std::memory_order_relaxed)) return;
  threads_.reserve(std::size_t(size_ - 1));
  try {
    for (std::size_t k = 1; k < std::size_t(size_); ++k) {
      const int cpu = cpus.empty() ? -1 : cpus[k % cpus.size()];
      threads_.emplace_back([this, k, cpu] {
        if (cpu >= 0) pin_this_thread(cpu);
        char name[16];
        fmt::format_to_n(name, sizeof name - 1, "{}{}", name_prefix_, k).out[0] = '\0';
        ::pthread_setname_np(::pthread_self(), name);
        serve(k);
      });
    }
  } catch (...) {
    // Short of threads, a round would wait for ever: none is kept.
    stop();
    throw;
  }
}

void ThreadTeam::stop() {
  if (stopping_.load(std::memory_order_relaxed)) return;
  stopping_.store(true, std::memory_order_relaxed);
  generation_.fetch_add(1, std::memory_order_release);
  generation_.notify_all();
  for (std::thread& t : threads_)
    if (t.joinable()) t.join();
  threads_.clear();
}

void ThreadTeam::serve(std::size_t k) {
  // run() waits for every part before it releases the next round, so each
  // wake-up is exactly one generation later than the last one seen.
  uint32_t seen = 0;
  for (;;) {
    generation_.wait(seen, std::memory_order_acquire);
    seen = generation_.load(std::memory_order_acquire);
    if (stopping_.load(std::memory_order_relaxed)) return;
    fn_(part_, k);
    if (pending_.fetch_sub(1, std::memory_order_acq_rel) == 1) pending_.notify_one();
  }
}

void ThreadTeam::run_erased(PartFn fn, void* part) {
  if (threads_.empty()) {  // one part, or not started, or stopped: every part on the caller
    for (std::size_t k = 0; k < std::size_t(size_); ++k) fn(part, k);
    return;
  }
  fn_ = fn, part_ = part;
  pending_.store(uint32_t(size_ - 1), std::memory_order_relaxed);
  // Release: the caller's writes, fn_, part_ and pending_ happen-before every thread's acquire.
  generation_.fetch_add(1, std::memory_order_release);
  generation_.notify_all();
  fn(part, 0);
  for (uint32_t left = pending_.load(std::memory_order_acquire); left != 0; left = pending_.load(std::memory_order_acquire))
    pending_.wait(left, std::memory_order_acquire);
}

}  // namespace posecast::server
