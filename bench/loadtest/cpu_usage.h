#pragma once
// CPU placement and accounting for the load test: which cores a child runs
// on (--server-cpus, --fleet-cpus: results are comparable run to run only
// when the server and the fleet do not take each other's cores), and how much
// CPU each of a process's threads used, read from /proc/PID/task/*/stat, so a
// run reports what each stage of the server cost (the tick thread, the I/O
// thread, the rest).
#include <sys/types.h>

#include <map>
#include <string>
#include <string_view>
#include <vector>

#include <tl/expected.hpp>

namespace posecast::loadtest {

// Highest CPU number a list may name (glibc's cpu_set_t holds CPU_SETSIZE = 1024).
inline constexpr int kMaxCpuNumber = 1023;

// "0", "0-3", "0,2-3": the CPUs in ascending order, each once. Errors name
// the part that is wrong: "x" is not a CPU number, "3-1" is a reversed range,
// a number above kMaxCpuNumber, an empty list or part.
tl::expected<std::vector<int>, std::string> parse_cpu_list(std::string_view text);

// The CPUs in `cpus` that this process may not run on (sched_getaffinity), as
// a message naming them and those it may use; nothing when all are allowed.
std::string unavailable_cpus(const std::vector<int>& cpus);

// CPU seconds: all of them (user + system), and the part in the kernel.
struct CpuTime {
  double seconds = 0, system = 0;
  CpuTime operator-(const CpuTime& earlier) const { return {seconds - earlier.seconds, system - earlier.system}; }
};
// The CPU time of each thread of `pid`, by thread id, with the thread's
// name (comm). Threads that end between two reads drop out; an unreadable
// process gives an empty map.
struct ThreadCpu {
  std::string name;
  CpuTime cpu;
};
std::map<pid_t, ThreadCpu> thread_cpu(pid_t pid);
// This process's CPU time so far.
CpuTime process_cpu();

// The server's stages from two thread_cpu() reads of it: `tick` is the
// thread named kTickThreadName and its workers (that name and a number),
// `io` the main thread (the I/O thread), `other` every other thread (NATS,
// the import worker, libnats' own). `tick_workers` is the workers' part of
// `tick` (the names with a number), so a report can tell how the tick's
// CPU was shared. The fan-out's writer threads (kIoThreadName and a number,
// --io-threads) count in `io`, and are `io_writers` of it. `io_system` is
// the kernel's part of `io` (expected to be mostly the fan-out's sends; the
// rest is user space, mostly posecast's own code).
struct StageCpu {
  double tick = 0, io = 0, other = 0;
  double tick_workers = 0, io_writers = 0, io_system = 0;
};
StageCpu stage_cpu(pid_t pid, const std::map<pid_t, ThreadCpu>& before, const std::map<pid_t, ThreadCpu>& after);

}  // namespace posecast::loadtest
