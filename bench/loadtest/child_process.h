#pragma once
// ChildProcess: fork/exec with stdout on a pipe, a line reader with a
// deadline, and a bounded SIGTERM -> SIGKILL stop. Raising the open-file
// limit first lets children inherit it.
#include <sys/types.h>

#include <chrono>
#include <optional>
#include <string>
#include <vector>

namespace posecast::loadtest {

// Raises the soft RLIMIT_NOFILE to the hard limit; returns the new soft limit.
uint64_t raise_file_limit();
// Directory of this executable (for finding posecast-server beside it).
std::string self_dir();

class ChildProcess {
 public:
  ChildProcess() = default;
  ChildProcess(const ChildProcess&) = delete;
  ChildProcess& operator=(const ChildProcess&) = delete;
  ~ChildProcess();

  // `cpus`: the cores the child may run on (empty: wherever it inherits).
  bool start(const std::vector<std::string>& argv, bool quiet_stderr, const std::vector<int>& cpus = {});
  // Next line of the child's stdout, without the newline; nullopt on EOF or timeout.
  std::optional<std::string> read_line(std::chrono::milliseconds timeout);
  // Everything left on stdout until EOF (bounded by timeout).
  std::string read_all(std::chrono::milliseconds timeout);
  // SIGTERM, wait up to `grace`, then SIGKILL. Returns the exit code (128+signal if killed).
  int stop(std::chrono::milliseconds grace);
  int wait(std::chrono::milliseconds timeout);
  pid_t pid() const { return pid_; }

 private:
  pid_t pid_ = -1;
  int out_ = -1;
  std::string buffer_;
};

}  // namespace posecast::loadtest
