#include "client/udp_verify.h"

#include <map>
#include <memory>
#include <thread>

#include <fmt/format.h>

#include "client/playout_check.h"

namespace posecast::client {

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

constexpr Micros kRenderStep{8000};  // the playout is sampled at 125 Hz
constexpr std::size_t kMaxStallIntervals = 3;

}  // namespace

nlohmann::json UdpVerifyReport::to_json() const {
  nlohmann::json j = {{"passed", passed}, {"transport", "udp"}, {"impairment", impairment}, {"seconds", seconds},
                      {"datagrams", datagrams}, {"bytes", bytes}, {"deltas", deltas}, {"keyframes", keyframes},
                      {"dropped", dropped}, {"failures", failures}, {"avatars", nlohmann::json::array()}};
  for (const Avatar& a : avatars)
    j["avatars"].push_back({{"id", a.id}, {"frames", a.frames}, {"lost", a.lost}, {"late", a.late},
                            {"duplicated", a.duplicated}, {"reordered", a.reordered}, {"checked", a.checked},
                            {"held", a.held}, {"blended_frames", a.blended_frames}, {"worst_error_over_tolerance", a.worst_error_over_tolerance},
                            {"longest_stall_ms", a.longest_stall_ms}, {"outage_stall_ms", a.outage_stall_ms},
                            {"playout_delay_mean_ms", a.playout_delay_mean_ms},
                            {"playout_delay_max_ms", a.playout_delay_max_ms}});
  return j;
}

std::string UdpVerifyReport::to_text() const {
  std::string s = fmt::format("udp: {} datagrams ({} deltas, {} keyframes), {} bytes, {} dropped, {:.1f} s{}\n", datagrams,
                              deltas, keyframes, bytes, dropped, seconds,
                              impairment.empty() ? "" : ", impaired " + impairment);
  for (const Avatar& a : avatars)
    s += fmt::format(
        "avatar {}: {} frames, lost {}, late {}, duplicated {}, reordered {}, blended {}; {} playouts checked, worst "
        "{:.2f} of the tolerance; longest stall {:.0f} ms ({:.0f} ms over an outage); playout delay {:.0f} ms mean, {:.0f} ms max\n",
        a.id, a.frames, a.lost, a.late, a.duplicated, a.reordered, a.blended_frames, a.checked, a.worst_error_over_tolerance,
        a.longest_stall_ms, a.outage_stall_ms, a.playout_delay_mean_ms, a.playout_delay_max_ms);
  for (const std::string& f : failures) s += "FAIL " + f + "\n";
  s += passed ? "PASS\n" : "FAIL\n";
  return s;
}

UdpVerifyReport verify_udp(UdpPlayback& playback, LocalReference* reference, std::size_t frames, Millis timeout,
                           const std::atomic<bool>& interrupted) {
  std::optional<PlayoutCheck> check;
  if (reference)
    check.emplace(reference->skin(), playback.avatars().begin()->second.view->layout.quantization,
                  double(playback.tick_period().count()) / 1e6);

  UdpVerifyReport rep;
  rep.impairment = playback.impairment().active() ? netsim::to_string(playback.impairment()) : "";
  const auto start = Clock::now();
  const auto deadline = start + timeout;
  Micros next_render{0};
  std::map<uint32_t, double> worst_over_tolerance;
  std::map<uint32_t, uint64_t> checked;
  while (Clock::now() < deadline && !interrupted) {
    const Micros now = playback.now();
    playback.receive(now);
    if (now >= next_render) {
      next_render = now + kRenderStep;
      playback.play(now);
      for (auto& [id, a] : playback.avatars()) {
        if (a.last.kind != Playout::Kind::kInterpolated && a.last.kind != Playout::Kind::kExtrapolated) continue;
        if (!check || !check->applies()) continue;
        const std::optional<uint16_t> clip = a.checkable_clip(a.last);
        if (!clip) continue;
        double& worst = worst_over_tolerance[id];
        worst = std::max(worst, check->check(a.last, *clip, a.view->locals));
        ++checked[id];
      }
    }
    bool done = true;
    for (const auto& [id, a] : playback.avatars()) done &= a.frames >= frames;
    if (done) break;
    std::this_thread::sleep_for(1ms);
  }
  rep.seconds = std::chrono::duration<double>(Clock::now() - start).count();
  const UdpCounters& u = playback.counters();
  rep.datagrams = u.datagrams, rep.bytes = u.bytes, rep.deltas = u.deltas, rep.keyframes = u.keyframes, rep.dropped = u.dropped;
  const double stall_limit_ms = double(kMaxStallIntervals * playback.divisor() * playback.tick_period().count()) / 1000;
  for (auto& [id, a] : playback.avatars()) {
    const JitterCounters& c = a.buffer->counters();
    UdpVerifyReport::Avatar r{.id = id, .frames = a.frames, .lost = c.lost, .late = c.late, .duplicated = c.duplicated,
                              .reordered = c.reordered, .checked = checked[id], .held = a.held,
                              .blended_frames = a.blended, .worst_error_over_tolerance = worst_over_tolerance[id],
                              .longest_stall_ms = a.longest_stall_ms, .outage_stall_ms = a.outage_stall_ms,
                              .playout_delay_mean_ms = double(c.playout_delay_mean.count()) / 1000,
                              .playout_delay_max_ms = double(c.playout_delay_max.count()) / 1000};
    if (r.frames < frames) rep.failures.push_back(fmt::format("avatar {}: {} of {} frames", id, r.frames, frames));
    if (r.worst_error_over_tolerance > 1)
      rep.failures.push_back(fmt::format("avatar {}: a played pose {:.2f}x the tolerance", id, r.worst_error_over_tolerance));
    if (r.longest_stall_ms > stall_limit_ms)
      rep.failures.push_back(fmt::format("avatar {}: stalled {:.0f} ms (limit {:.0f})", id, r.longest_stall_ms, stall_limit_ms));
    const double outage_limit_ms = stall_limit_ms + double(playback.impairment().outage_duration.count()) / 1000;
    if (r.outage_stall_ms > outage_limit_ms)
      rep.failures.push_back(fmt::format("avatar {}: stalled {:.0f} ms over the outage (limit {:.0f}): no recovery", id,
                                         r.outage_stall_ms, outage_limit_ms));
    rep.avatars.push_back(r);
  }
  if (check && !check->applies()) rep.failures.push_back("--against has non-LINEAR keys: the playout tolerance does not apply");
  rep.passed = rep.failures.empty();
  return rep;
}

}  // namespace posecast::client
