#include "bench/loadtest/cpu_usage.h"

#include <sched.h>
#include <sys/resource.h>
#include <unistd.h>

#include <algorithm>
#include <charconv>
#include <filesystem>
#include <fstream>
#include <sstream>

#include <fmt/format.h>
#include <fmt/ranges.h>

#include "server/thread_names.h"

namespace posecast::loadtest {

namespace {

tl::expected<int, std::string> cpu_number(std::string_view s) {
  int n = 0;
  const auto [end, err] = std::from_chars(s.data(), s.data() + s.size(), n);
  if (s.empty() || err != std::errc() || end != s.data() + s.size() || n < 0)
    return tl::unexpected(fmt::format("\"{}\" is not a CPU number", s));
  if (n > kMaxCpuNumber) return tl::unexpected(fmt::format("CPU {} is above {}", n, kMaxCpuNumber));
  return n;
}

}  // namespace

tl::expected<std::vector<int>, std::string> parse_cpu_list(std::string_view text) {
  std::vector<int> cpus;
  if (text.empty()) return tl::unexpected(std::string("the CPU list is empty"));
  while (true) {
    const std::size_t comma = text.find(',');
    const std::string_view part = text.substr(0, comma);
    const std::size_t dash = part.find('-');
    auto first = cpu_number(part.substr(0, dash));
    if (!first) return tl::unexpected(first.error());
    auto last = dash == std::string_view::npos ? first : cpu_number(part.substr(dash + 1));
    if (!last) return tl::unexpected(last.error());
    if (*last < *first) return tl::unexpected(fmt::format("\"{}\" is a reversed range", part));
    for (int c = *first; c <= *last; ++c) cpus.push_back(c);
    if (comma == std::string_view::npos) break;
    text.remove_prefix(comma + 1);
  }
  std::sort(cpus.begin(), cpus.end());
  cpus.erase(std::unique(cpus.begin(), cpus.end()), cpus.end());
  return cpus;
}

std::string unavailable_cpus(const std::vector<int>& cpus) {
  cpu_set_t allowed;
  CPU_ZERO(&allowed);
  if (::sched_getaffinity(0, sizeof allowed, &allowed) != 0) return "the CPUs this process may use are unknown";
  std::vector<int> missing, usable;
  for (const int c : cpus)
    if (!CPU_ISSET(c, &allowed)) missing.push_back(c);
  if (missing.empty()) return {};
  for (int c = 0; c <= kMaxCpuNumber; ++c)
    if (CPU_ISSET(c, &allowed)) usable.push_back(c);
  return fmt::format("CPU {} not available here (this process may use {})", fmt::join(missing, ","), fmt::join(usable, ","));
}

std::map<pid_t, ThreadCpu> thread_cpu(pid_t pid) {
  std::map<pid_t, ThreadCpu> out;
  const double ticks_per_s = double(::sysconf(_SC_CLK_TCK));
  std::error_code ec;
  for (const auto& task : std::filesystem::directory_iterator(fmt::format("/proc/{}/task", pid), ec)) {
    std::ifstream f(task.path() / "stat");
    std::string stat((std::istreambuf_iterator<char>(f)), std::istreambuf_iterator<char>());
    // "TID (COMM) STATE ..." with COMM free to hold spaces and parentheses: the last ')' ends it.
    const std::size_t open = stat.find('('), close = stat.rfind(')');
    if (open == std::string::npos || close == std::string::npos || close < open) continue;
    std::istringstream rest(stat.substr(close + 1));
    std::string field;
    unsigned long long utime = 0, stime = 0;
    // After COMM, fields 3 to 13 (proc(5)), then utime (14) and stime (15), in clock ticks.
    for (int i = 3; i <= 13; ++i) rest >> field;
    if (!(rest >> utime >> stime)) continue;
    pid_t tid = 0;
    const std::string name = task.path().filename().string();
    std::from_chars(name.data(), name.data() + name.size(), tid);
    out[tid] = ThreadCpu{stat.substr(open + 1, close - open - 1),
                         CpuTime{double(utime + stime) / ticks_per_s, double(stime) / ticks_per_s}};
  }
  return out;
}

CpuTime process_cpu() {
  rusage u{};
  getrusage(RUSAGE_SELF, &u);
  const double user = double(u.ru_utime.tv_sec) + double(u.ru_utime.tv_usec) / 1e6;
  const double system = double(u.ru_stime.tv_sec) + double(u.ru_stime.tv_usec) / 1e6;
  return {user + system, system};
}

StageCpu stage_cpu(pid_t pid, const std::map<pid_t, ThreadCpu>& before, const std::map<pid_t, ThreadCpu>& after) {
  StageCpu s;
  for (const auto& [tid, t] : after) {
    const auto b = before.find(tid);
    const CpuTime cpu = b == before.end() ? t.cpu : t.cpu - b->second.cpu;
    const double used = cpu.seconds;
    if (t.name.starts_with(server::kTickThreadName)) {  // the tick thread and its workers (posecast-tickN)
      s.tick += used;
      if (t.name != server::kTickThreadName) s.tick_workers += used;
    }
    else if (tid == pid) s.io += used, s.io_system += cpu.system;
    else if (t.name.starts_with(server::kIoThreadName)) s.io += used, s.io_writers += used, s.io_system += cpu.system;
    else s.other += used;
  }
  return s;
}

}  // namespace posecast::loadtest
