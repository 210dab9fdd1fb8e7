// server/log: the line formats against hand-written lines and hand-checked
// UTC dates (date -u -d @SECONDS), and JSON lines read back by a JSON parser.
#include <gtest/gtest.h>

#include <nlohmann/json.hpp>

#include "server/log.h"

using namespace posecast::server;
using namespace std::chrono_literals;
using nlohmann::json;

namespace {

std::chrono::system_clock::time_point at(std::chrono::milliseconds since_epoch) {
  return std::chrono::system_clock::time_point(since_epoch);
}

}  // namespace

TEST(Log, TimestampsAreIso8601UtcWithMilliseconds) {
  EXPECT_EQ(iso8601_utc_ms(at(0ms)), "1970-01-01T00:00:00.000Z");
  EXPECT_EQ(iso8601_utc_ms(at(1700000000123ms)), "2023-11-14T22:13:20.123Z");
  EXPECT_EQ(iso8601_utc_ms(at(951782400999ms)), "2000-02-29T00:00:00.999Z");  // a leap day
  // Sub-millisecond parts are cut, never rounded up into the next second.
  EXPECT_EQ(iso8601_utc_ms(at(1700000000999ms) + 900us), "2023-11-14T22:13:20.999Z");
}

TEST(Log, TextLinesAreTimestampLevelEventThenFields) {
  const json fields = {{"peer", "127.0.0.1:50312"}, {"client", "my viewer"}, {"reason", "peer closed"}, {"clients", 3}};
  EXPECT_EQ(format_log_line(LogFormat::kText, at(1700000000123ms), LogLevel::kInfo, "disconnect", fields),
            "2023-11-14T22:13:20.123Z info disconnect client=\"my viewer\" clients=3 peer=127.0.0.1:50312 "
            "reason=\"peer closed\"\n");
  EXPECT_EQ(format_log_line(LogFormat::kText, at(0ms), LogLevel::kWarn, "scene_warning", json::object()),
            "1970-01-01T00:00:00.000Z warn scene_warning\n");
  EXPECT_EQ(format_log_line(LogFormat::kText, at(0ms), LogLevel::kError, "x", {{"client", nullptr}, {"empty", ""}}),
            "1970-01-01T00:00:00.000Z error x client=null empty=\"\"\n");
}

TEST(Log, JsonLinesAreOneObjectWithTsLevelEventFirst) {
  const json fields = {{"peer", "[::1]:7"}, {"since_reset", {{"ticks", 8}}}};
  const std::string line = format_log_line(LogFormat::kJson, at(1700000000123ms), LogLevel::kError, "stats", fields);
  ASSERT_EQ(line.back(), '\n');
  EXPECT_EQ(line.rfind("{\"ts\":\"2023-11-14T22:13:20.123Z\",\"level\":\"error\",\"event\":\"stats\",", 0), 0u) << line;
  const json j = json::parse(line);
  EXPECT_EQ(j, json({{"ts", "2023-11-14T22:13:20.123Z"}, {"level", "error"}, {"event", "stats"}, {"peer", "[::1]:7"},
                     {"since_reset", {{"ticks", 8}}}}));
}

TEST(Log, EveryLineIsOneLineWhateverTheValues) {
  const json fields = {{"error", "first\nsecond\r\n"}, {"file", std::string("bad\xff\xfe utf-8")}};
  for (const LogFormat f : {LogFormat::kText, LogFormat::kJson}) {
    const std::string line = format_log_line(f, at(0ms), LogLevel::kWarn, "e", fields);
    EXPECT_EQ(line.find('\n'), line.size() - 1) << line;
    EXPECT_EQ(line.find('\r'), std::string::npos) << line;
    EXPECT_NE(line.find("\xef\xbf\xbd"), std::string::npos) << "invalid UTF-8 becomes U+FFFD: " << line;
  }
  const json parsed = json::parse(format_log_line(LogFormat::kJson, at(0ms), LogLevel::kWarn, "e", fields), nullptr, false);
  EXPECT_FALSE(parsed.is_discarded());
}

TEST(Log, LevelAndFormatNames) {
  EXPECT_EQ(to_string(LogLevel::kInfo), "info");
  EXPECT_EQ(to_string(LogLevel::kWarn), "warn");
  EXPECT_EQ(to_string(LogLevel::kError), "error");
  EXPECT_EQ(parse_log_format("text"), LogFormat::kText);
  EXPECT_EQ(parse_log_format("json"), LogFormat::kJson);
  EXPECT_EQ(parse_log_format("JSON"), std::nullopt);
  EXPECT_EQ(parse_log_format(""), std::nullopt);
}
