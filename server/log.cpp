#include "server/log.h"

#include <unistd.h>

#include <atomic>
#include <cerrno>
#include <ctime>

#include <fmt/format.h>

namespace posecast::server {

namespace {

using nlohmann::json;

std::atomic<LogFormat> g_format{LogFormat::kText};

std::string dump_json(const json& j) { return j.dump(-1, ' ', false, json::error_handler_t::replace); }

bool is_bare(const std::string& s) {
  if (s.empty()) return false;
  for (const char c : s) {
    const bool ok = (c >= 'a' && c <= 'z') || (c >= 'A' && c <= 'Z') || (c >= '0' && c <= '9') || c == '.' || c == '_' ||
                    c == ':' || c == '/' || c == '@' || c == '+' || c == '-';
    if (!ok) return false;
  }
  return true;
}

void write_all(const std::string& line) {
  const char* p = line.data();
  std::size_t left = line.size();
  while (left > 0) {
    const ssize_t n = ::write(STDERR_FILENO, p, left);
    if (n < 0 && errno == EINTR) continue;
    if (n <= 0) return;
    p += n;
    left -= std::size_t(n);
  }
}

}  // namespace

std::string_view to_string(LogLevel level) {
  switch (level) {
    case LogLevel::kInfo: return "info";
    case LogLevel::kWarn: return "warn";
    case LogLevel::kError: return "error";
  }
  return "error";
}

std::optional<LogFormat> parse_log_format(std::string_view name) {
  if (name == "text") return LogFormat::kText;
  if (name == "json") return LogFormat::kJson;
  return std::nullopt;
}

std::string iso8601_utc_ms(std::chrono::system_clock::time_point t) {
  using namespace std::chrono;
  const auto ms = floor<milliseconds>(t).time_since_epoch().count();
  const std::time_t seconds = std::time_t(ms / 1000 - (ms % 1000 < 0 ? 1 : 0));
  const long millis = long(ms - int64_t(seconds) * 1000);
  std::tm utc{};
  gmtime_r(&seconds, &utc);
  return fmt::format("{:04}-{:02}-{:02}T{:02}:{:02}:{:02}.{:03}Z", utc.tm_year + 1900, utc.tm_mon + 1, utc.tm_mday,
                     utc.tm_hour, utc.tm_min, utc.tm_sec, millis);
}

std::string format_log_line(LogFormat format, std::chrono::system_clock::time_point t, LogLevel level,
                            std::string_view event, const json& fields) {
  const std::string ts = iso8601_utc_ms(t);
  if (format == LogFormat::kJson) {
    // ordered_json: ts, level and event first, as a reader scanning the lines expects.
    nlohmann::ordered_json line;
    line["ts"] = ts;
    line["level"] = to_string(level);
    line["event"] = event;
    for (const auto& [key, value] : fields.items()) line[key] = value;
    return line.dump(-1, ' ', false, nlohmann::ordered_json::error_handler_t::replace) + "\n";
  }
  std::string line = fmt::format("{} {} {}", ts, to_string(level), event);
  for (const auto& [key, value] : fields.items()) {
    line.append(" ").append(key).append("=");
    line.append(value.is_string() && is_bare(value.get_ref<const std::string&>()) ? value.get_ref<const std::string&>()
                                                                                   : dump_json(value));
  }
  return line + "\n";
}

void set_log_format(LogFormat format) { g_format.store(format, std::memory_order_relaxed); }

void log_event(LogLevel level, std::string_view event, const json& fields) {
  write_all(format_log_line(g_format.load(std::memory_order_relaxed), std::chrono::system_clock::now(), level, event, fields));
}

}  // namespace posecast::server
