// The load test's CPU lists and per-thread accounting: lists parsed against
// hand-written expectations, and the stages of this very process, whose
// threads' names and work the test chooses.
#include <pthread.h>
#include <sys/syscall.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <string>
#include <thread>

#include <gtest/gtest.h>

#include "bench/loadtest/cpu_usage.h"
#include "server/thread_names.h"

using namespace posecast::loadtest;

TEST(CpuList, SinglesRangesAndListsInAscendingOrderOnce) {
  EXPECT_EQ(parse_cpu_list("0").value(), std::vector<int>({0}));
  EXPECT_EQ(parse_cpu_list("0-3").value(), std::vector<int>({0, 1, 2, 3}));
  EXPECT_EQ(parse_cpu_list("6,0-1,1").value(), std::vector<int>({0, 1, 6}));
  EXPECT_EQ(parse_cpu_list("1023").value(), std::vector<int>({1023}));
}

TEST(CpuList, MalformedListsAreNamedErrors) {
  EXPECT_EQ(parse_cpu_list("").error(), "the CPU list is empty");
  EXPECT_EQ(parse_cpu_list("x").error(), "\"x\" is not a CPU number");
  EXPECT_EQ(parse_cpu_list("0,").error(), "\"\" is not a CPU number");
  EXPECT_EQ(parse_cpu_list("-1").error(), "\"\" is not a CPU number");
  EXPECT_EQ(parse_cpu_list("3-1").error(), "\"3-1\" is a reversed range");
  EXPECT_EQ(parse_cpu_list("1024").error(), "CPU 1024 is above 1023");
  EXPECT_EQ(parse_cpu_list("0-2x").error(), "\"2x\" is not a CPU number");
}

TEST(CpuList, CpusOutsideThisProcessAffinityAreNamed) {
  cpu_set_t allowed;
  ASSERT_EQ(sched_getaffinity(0, sizeof allowed, &allowed), 0);
  int first = 0;
  while (!CPU_ISSET(first, &allowed)) ++first;
  EXPECT_EQ(unavailable_cpus({first}), "");
  if (!CPU_ISSET(kMaxCpuNumber, &allowed)) {
    EXPECT_NE(unavailable_cpus({first, kMaxCpuNumber}).find("CPU 1023 not available here"), std::string::npos);
  }
}

// A thread named as the server names its tick, and one named as its first
// worker, spin while this (main) thread sleeps: both spins are the tick
// stage, the worker's also its workers' part, the main thread's CPU the I/O
// stage, and nothing is left for `other`.
TEST(StageCpu, TheTickThreadAndItsWorkersByNameAndTheMainThreadAsIo) {
  const pid_t self = ::getpid();
  std::atomic<int> named{0};
  std::atomic<bool> stop{false};
  const auto spin = [&](std::string name) {
    ::pthread_setname_np(::pthread_self(), name.c_str());
    ++named;
    volatile double x = 0;
    while (!stop) x = x + 1;
  };
  std::thread spinner(spin, std::string(posecast::server::kTickThreadName));
  std::thread worker(spin, std::string(posecast::server::kTickThreadName) + "1");
  while (named < 2) std::this_thread::yield();
  const auto before = thread_cpu(self);
  ASSERT_TRUE(before.contains(self));
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const auto after = thread_cpu(self);  // read while it still runs: an ended thread drops out
  stop = true;
  spinner.join();
  worker.join();
  int named_tick = 0;
  for (const auto& [tid, t] : after) named_tick += t.name == posecast::server::kTickThreadName;
  EXPECT_EQ(named_tick, 1);
  const StageCpu s = stage_cpu(self, before, after);
  EXPECT_GT(s.tick, 0.0);  // 300 ms of spinning: at least one clock tick (10 ms) even on a busy machine
  EXPECT_GT(s.tick, s.io);
  EXPECT_GT(s.tick_workers, 0.0);
  EXPECT_LT(s.tick_workers, s.tick);  // the tick thread spun too
  EXPECT_EQ(s.other, 0.0);
}

// A thread named as the server names its first writer makes system calls
// (getppid enters the kernel every time) while another, also a writer,
// spins in user space: both are the I/O stage and its writers', and the
// kernel's part of the stage is some of it but not all.
TEST(StageCpu, TheKernelsPartOfTheIoStageFromEachThreadsSystemTime) {
  const pid_t self = ::getpid();
  std::atomic<int> named{0};
  std::atomic<bool> stop{false};
  const auto name_this = [&](int k) {
    const std::string name = std::string(posecast::server::kIoThreadName) + std::to_string(k);
    ::pthread_setname_np(::pthread_self(), name.c_str());
    ++named;
  };
  std::thread in_kernel([&] {
    name_this(1);
    while (!stop) ::syscall(SYS_getppid);
  });
  std::thread in_user([&] {
    name_this(2);
    volatile double x = 0;
    while (!stop) x = x + 1;
  });
  while (named < 2) std::this_thread::yield();
  const auto before = thread_cpu(self);
  std::this_thread::sleep_for(std::chrono::milliseconds(300));
  const auto after = thread_cpu(self);
  stop = true;
  in_kernel.join();
  in_user.join();
  const StageCpu s = stage_cpu(self, before, after);
  EXPECT_GT(s.io_writers, 0.0);
  EXPECT_GT(s.io_system, 0.0);  // 300 ms of system calls: at least one clock tick (10 ms) in the kernel
  EXPECT_LT(s.io_system, s.io);  // the user-space spin is none of it
  EXPECT_EQ(s.tick, 0.0);
  // Each thread's split on its own: the spinner's time is user time (a
  // swapped utime and stime would put it all in the kernel), and the thread
  // that makes system calls has more kernel time than the spinner.
  const auto delta = [&](const char* name) {
    for (const auto& [tid, t] : after)
      if (t.name == name && before.contains(tid)) return t.cpu - before.at(tid).cpu;
    ADD_FAILURE() << "no thread " << name;
    return CpuTime{};
  };
  const std::string writer = posecast::server::kIoThreadName;
  const CpuTime spinner = delta((writer + "2").c_str()), caller = delta((writer + "1").c_str());
  EXPECT_GT(spinner.seconds, 0.05);
  EXPECT_LE(spinner.system, 0.1 * spinner.seconds + 0.02);  // two clock ticks of slack
  EXPECT_GT(caller.system, spinner.system);
}

// The process's split (getrusage, the bare server's): a spin in user space
// is user time, not the kernel's.
TEST(ProcessCpu, AUserSpaceSpinIsUserTime) {
  const CpuTime before = process_cpu();
  volatile double x = 0;
  for (const auto end = std::chrono::steady_clock::now() + std::chrono::milliseconds(200);
       std::chrono::steady_clock::now() < end;)
    for (int i = 0; i < 100000; ++i) x = x + 1;
  const CpuTime spun = process_cpu() - before;
  EXPECT_GT(spun.seconds, 0.05);
  EXPECT_LE(spun.system, 0.1 * spun.seconds + 0.02);  // the clock reads are in the vDSO
}
