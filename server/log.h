#pragma once
// The server's log: one line per event on stderr, each with an ISO-8601 UTC
// timestamp (milliseconds), a level and an event name, then the event's fields:
//   text: 2025-01-02T03:04:05.678Z info disconnect client=viewer peer=127.0.0.1:50312 reason="peer closed"
//   json: {"ts":"2025-01-02T03:04:05.678Z","level":"info","event":"disconnect","client":"viewer",...}
// In text, a string field is written bare when it holds only [A-Za-z0-9._:/@+-]
// and as a JSON string otherwise; numbers, booleans, null, objects and arrays
// as JSON. Either way a line is one line: newlines in values are escaped.
// stdout is not a log: it carries only the `listening on HOST:PORT` line.
// Events come at load, connect, disconnect and from the stats timer, never
// from the tick (STYLE.md 32). Any thread: each line is one write(2).
#include <chrono>
#include <optional>
#include <string>
#include <string_view>

#include <nlohmann/json.hpp>

namespace posecast::server {

enum class LogLevel { kInfo, kWarn, kError };
enum class LogFormat { kText, kJson };

std::string_view to_string(LogLevel level);  // "info", "warn", "error"
// "text" or "json"; nullopt for anything else.
std::optional<LogFormat> parse_log_format(std::string_view name);

// "2025-01-02T03:04:05.678Z": UTC, milliseconds truncated.
std::string iso8601_utc_ms(std::chrono::system_clock::time_point t);

// One line, newline included. `fields` is a JSON object (nlohmann keeps its
// keys sorted) whose keys are not ts, level or event; bytes that are not
// UTF-8 (a file name, say) are written as U+FFFD.
std::string format_log_line(LogFormat format, std::chrono::system_clock::time_point t, LogLevel level,
                            std::string_view event, const nlohmann::json& fields);

// Process-wide; main sets it once, before anything is logged. Default text.
void set_log_format(LogFormat format);
// Writes the event, stamped now, to stderr. Errors writing are ignored: a log
// reader that went away must not stop the server.
void log_event(LogLevel level, std::string_view event, const nlohmann::json& fields = nlohmann::json::object());

}  // namespace posecast::server
