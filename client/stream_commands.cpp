// Stream commands: watch, verify, render (live or from a file).
#include <signal.h>
#include <unistd.h>

#include <atomic>
#include <chrono>
#include <cstdio>
#include <iostream>
#include <thread>

#include <fmt/format.h>

#include "anim/playback.h"
#include "client/ascii_renderer.h"
#include "client/backoff.h"
#include "client/commands.h"
#include "client/connection.h"
#include "client/exit_codes.h"
#include "client/local_reference.h"
#include "client/png_renderer.h"
#include "client/stream_decoder.h"
#include "client/stream_verifier.h"
#include "client/udp_verify.h"
#include "netsim/impairment.h"

namespace posecast::client {

namespace {

using Clock = std::chrono::steady_clock;
using namespace std::chrono_literals;

std::atomic<bool> g_interrupted{false};
void on_sigint(int) { g_interrupted = true; }

struct StreamOptions {
  std::string host = "127.0.0.1";
  uint16_t port = 7400;
  std::string avatar = "*";
  std::string encoding = "TRS_Q";
  std::string space;  // default per encoding (CONVENTIONS.md 9)
  uint32_t divisor = 1;
  bool fill = false;  // subscribe "fill": interpolated frames between a reduced level of detail's (PROTOCOL.md §6)
  double timeout_s = 5;  // connect, handshake and subscribe, each
  bool reconnect = false;
};

void add_stream_options(CLI::App* cmd, StreamOptions& o) {
  cmd->add_option("--host", o.host, "Server address")->capture_default_str();
  cmd->add_option("--port", o.port, "Server port")->capture_default_str();
  cmd->add_option("--avatar", o.avatar, "Avatar name or id, or * for all")->capture_default_str();
  cmd->add_option("--encoding", o.encoding, "MAT43_F32 | TRS_F32 | TRS_Q")
      ->check(CLI::IsMember({"MAT43_F32", "TRS_F32", "TRS_Q"}))->capture_default_str();
  cmd->add_option("--space", o.space, "local | model | palette (default: palette for MAT43_F32, else local)")
      ->check(CLI::IsMember({"local", "model", "palette"}));
  cmd->add_option("--rate-divisor", o.divisor, "Receive every d-th tick")->check(CLI::Range(1, 240));
  cmd->add_flag("--fill", o.fill,
                "A frame on every tick: the server interpolates the ticks an avatar's level of detail skips (not with --udp "
                "or --rate-divisor)");
}

// --udp and its options, the same for verify, watch and render.
void add_udp_options(CLI::App* cmd, bool& udp, UdpPlayoutOptions& o) {
  cmd->add_flag("--udp", udp, "Frames as UDP datagrams (deltas, PROTOCOL.md §12) through the jitter buffer");
  cmd->add_option("--impair", o.impair,
                  "With --udp: impair the receive path, e.g. loss=5%,delay=80ms,jitter=20ms,reorder=1%,dup=0.5%,outage=3s+1s,seed=1")
      ->check([](const std::string& v) -> std::string { auto s = netsim::parse_impairment(v); return s ? "" : s.error(); });
  cmd->add_option("--jitter-buffer", o.jitter_buffer_ms, "With --udp: playout delay in ms (default: three send intervals)")
      ->check(CLI::Range(0.0, 10000.0));
}

void add_reconnect_flag(CLI::App* cmd, StreamOptions& o) {
  cmd->add_flag("--reconnect", o.reconnect,
                "On a lost or refused connection, connect again (backoff 0.1 s doubling to 5 s) and resubscribe");
}

// An open, subscribed stream: the connection, the server's WELCOME and the avatars subscribed.
struct Subscription {
  Connection conn;
  proto::Welcome welcome;
  std::vector<uint32_t> avatars;
  nlohmann::json reply;  // the `subscribed` reply (its "udp" object with "udp": true)
};

// The subscribe request the options describe, or a usage error. Built once,
// so a reconnect resubscribes with exactly the same request.
tl::expected<proto::ControlRequest, std::string> subscribe_request(const StreamOptions& o) {
  proto::ControlRequest sub;
  sub.type = proto::RequestType::kSubscribe;
  sub.avatars = o.avatar == "*" ? proto::AvatarSelector{true, {}} : proto::AvatarSelector{false, {o.avatar}};
  proto::parse_encoding(o.encoding, sub.encoding);
  sub.space = sub.encoding == proto::Encoding::kMat43F32 ? proto::Space::kPalette : proto::Space::kLocal;
  if (!o.space.empty()) proto::parse_space(o.space, sub.space);
  if (!proto::encoding_allows(sub.encoding, sub.space))
    return tl::unexpected(fmt::format("{} carries local space only", o.encoding));
  sub.rate_divisor = o.divisor;
  if (o.fill && o.divisor != 1) return tl::unexpected(std::string("--fill needs --rate-divisor 1"));
  sub.fill = o.fill;
  return sub;
}

// What a subscribe request cannot have with --udp (verify, watch, render).
std::optional<std::string> udp_refusal(const proto::ControlRequest& sub) {
  if (sub.encoding != proto::Encoding::kTrsQ) return "--udp streams are TRS_Q";
  if (sub.fill) return "--fill is for TCP and WebSocket streams: --udp interpolates in its jitter buffer";
  return std::nullopt;
}

// Connects, handshakes and subscribes, each step within `timeout`.
ClientResult<std::unique_ptr<Subscription>> open_stream(const StreamOptions& o, const proto::ControlRequest& sub, Millis timeout) {
  auto s = std::make_unique<Subscription>();
  if (auto c = s->conn.connect(o.host, o.port, timeout); !c) return ClientFail(std::move(c.error()));
  auto w = s->conn.handshake("posecast-client", timeout);
  if (!w) return ClientFail(std::move(w.error()));
  s->welcome = *w;
  if (auto r = s->conn.send_request(sub); !r) return ClientFail(std::move(r.error()));
  auto reply = s->conn.await_reply("subscribed", timeout, [](const Message&) {});
  if (!reply) {
    reply.error().message = "subscribe: " + reply.error().message;
    return ClientFail(std::move(reply.error()));
  }
  const auto ids = reply->find("avatars");
  if (ids == reply->end() || !ids->is_array())
    return ClientFail(ClientError{ClientErrorCode::kBadReply, "subscribe: the reply has no \"avatars\" array"});
  for (const auto& id : *ids) {
    if (!id.is_number_unsigned() || id.get<uint64_t>() > UINT32_MAX)
      return ClientFail(ClientError{ClientErrorCode::kBadReply, "subscribe: an avatar id is not a u32"});
    s->avatars.push_back(id.get<uint32_t>());
  }
  if (s->avatars.empty()) return ClientFail(ClientError{ClientErrorCode::kNoAvatars, "the server has no avatars"});
  s->reply = std::move(*reply);
  return s;
}

// open_stream, and with --reconnect again after each lost or refused
// connection, waiting as `backoff` says, until `deadline` or Ctrl-C. Returns
// the last error when it gives up.
ClientResult<std::unique_ptr<Subscription>> open_stream_retrying(const StreamOptions& o, const proto::ControlRequest& sub,
                                                            Backoff& backoff, Clock::time_point deadline) {
  const Millis setup(int64_t(o.timeout_s * 1000));
  for (bool retried = false;; retried = true) {
    const auto left = std::chrono::duration_cast<Millis>(deadline - Clock::now());
    auto s = open_stream(o, sub, std::clamp(left, Millis(1), setup));
    if (s) {
      if (retried) std::cerr << fmt::format("posecast-client: connected to server {:016x}\n", (*s)->welcome.server_id);
      backoff.reset();
      return s;
    }
    if (!o.reconnect || !is_connection_lost(s.error().code)) return s;
    const Millis wait = backoff.next();
    if (Clock::now() + wait >= deadline) return s;
    std::cerr << fmt::format("posecast-client: reconnecting in {} ms: {}\n", wait.count(), s.error().message);
    // Sleep in slices so that Ctrl-C ends the wait.
    for (const auto until = Clock::now() + wait; Clock::now() < until;) {
      if (g_interrupted) return s;
      std::this_thread::sleep_for(std::min<Clock::duration>(until - Clock::now(), 50ms));
    }
  }
}

bool parse_size(const std::string& s, int& w, int& h) {
  return std::sscanf(s.c_str(), "%dx%d", &w, &h) == 2 && w >= 8 && h >= 4 && w <= 8192 && h <= 8192;
}

int usage_error(const std::string& msg) {
  std::cerr << "posecast-client: " << msg << "\n";
  return kExitUsage;
}

int stream_error(const ClientError& e) {
  std::cerr << "posecast-client: " << e.message << "\n";
  return exit_code_for(e.code);
}

// The subscribe request with "udp": true, opened, and its UDP playback.
struct UdpStream {
  std::unique_ptr<Subscription> sub;
  std::unique_ptr<UdpPlayback> playback;
};

constexpr Millis kUdpSetupTimeout{5000};  // for the SKELETONs after the subscribed reply

// The callers check first that the subscription is TRS_Q (a usage error).
ClientResult<UdpStream> open_udp_stream(const StreamOptions& o, proto::ControlRequest sub, const UdpPlayoutOptions& playout,
                                        const LocalReference* reference) {
  sub.udp = true;
  auto s = open_stream(o, sub, Millis(int64_t(o.timeout_s * 1000)));
  if (!s) return ClientFail(std::move(s.error()));
  const UdpSession session{(*s)->conn, (*s)->welcome, (*s)->avatars, (*s)->reply, o.host, o.divisor};
  auto p = UdpPlayback::open(session, playout, reference, kUdpSetupTimeout);
  if (!p) return ClientFail(std::move(p.error()));
  return UdpStream{std::move(*s), std::move(*p)};
}

// ---- verify ----------------------------------------------------------------

struct VerifyOptions {
  StreamOptions stream;
  std::size_t frames = 60;
  std::string against;
  int skin = 0;
  bool json = false;
  double timeout_s = -1;  // default: frames at the tick rate, twice, plus 5 s
  VerifyThresholds t;
  bool udp = false;
  UdpPlayoutOptions udp_playout;
};

using Seconds = std::chrono::duration<double>;

// The "plus 5 s" of the default --timeout; it is also all the default allows
// before the first WELCOME, since the tick rate is not known until then.
constexpr Seconds kVerifySlack{5.0};
// Avatars per `state` request: the server answers at most 16 (kMaxStateAvatars).
constexpr std::size_t kStateRequestAvatars = 16;

int run_verify(const VerifyOptions& o) {
  std::optional<LocalReference> reference;
  if (!o.against.empty()) {
    auto r = LocalReference::load(o.against, o.skin);
    if (!r) return usage_error(r.error());
    reference = std::move(*r);
  }
  auto sub = subscribe_request(o.stream);
  if (!sub) return usage_error(sub.error());
  if (o.udp) {
    if (auto why = udp_refusal(*sub)) return usage_error(*why);
    auto u = open_udp_stream(o.stream, *sub, o.udp_playout, reference ? &*reference : nullptr);
    if (!u) return stream_error(u.error());
    const Seconds timeout = o.timeout_s > 0 ? Seconds(o.timeout_s)
                                            : Seconds(2.0 * double(o.frames * o.stream.divisor) / u->sub->welcome.tick_hz) + kVerifySlack;
    const UdpVerifyReport report = verify_udp(*u->playback, reference ? &*reference : nullptr, o.frames,
                                              std::chrono::duration_cast<Millis>(timeout), g_interrupted);
    if (o.json) std::cout << report.to_json().dump() << "\n";
    else std::cout << report.to_text();
    return report.passed ? kExitOk : kExitCheckFailed;
  }
  const auto started = Clock::now();
  auto until = [&](Seconds d) { return started + std::chrono::duration_cast<Clock::duration>(d); };
  Backoff backoff;
  auto s = open_stream_retrying(o.stream, *sub, backoff, until(o.timeout_s > 0 ? Seconds(o.timeout_s) : kVerifySlack));
  if (!s) return stream_error(s.error());
  // One tick rate for the whole run: a restarted server that changed it
  // would make the cadence checks compare with the wrong period.
  const int hz = (*s)->welcome.tick_hz;
  const Seconds timeout = o.timeout_s > 0 ? Seconds(o.timeout_s) : Seconds(2.0 * double(o.frames * o.stream.divisor) / hz) + kVerifySlack;
  StreamVerifier verifier(hz, o.stream.divisor, o.t, reference ? &*reference : nullptr);
  const auto deadline = until(timeout);
  std::size_t last_progress = 0;
  while (Clock::now() < deadline && !g_interrupted) {
    auto m = (*s)->conn.read(200ms);
    if (!m) {
      if (m.error().code == ClientErrorCode::kTimeout) continue;
      if (!o.stream.reconnect || !is_connection_lost(m.error().code)) return stream_error(m.error());
      std::cerr << "posecast-client: connection lost: " << m.error().message << "\n";
      s = open_stream_retrying(o.stream, *sub, backoff, deadline);
      if (!s && g_interrupted) break;  // report what came so far, as Ctrl-C does while streaming
      if (!s) return stream_error(s.error());
      if ((*s)->welcome.tick_hz != hz)
        return usage_error(fmt::format("the server came back at {} Hz instead of {} Hz", (*s)->welcome.tick_hz, hz));
      verifier.begin_epoch();
      continue;
    }
    verifier.on_message(*m, Clock::now());
    std::size_t done = 0;
    for (uint32_t id : (*s)->avatars) done += verifier.frames(id) >= o.frames;
    if (done == (*s)->avatars.size()) break;
    const auto elapsed = std::size_t(std::chrono::duration<double>(Clock::now() - started).count());
    if (elapsed > last_progress) {  // a progress line on stderr once a second
      last_progress = elapsed;
      std::cerr << fmt::format("verify: {} of {} avatars complete, {:.0f} s left\n", done, (*s)->avatars.size(),
                               std::chrono::duration<double>(deadline - Clock::now()).count());
    }
  }
  // Blended frames: the server's recorded mixer states (PROTOCOL.md §4
  // `state`) for their ticks, replayed here by the same anim::Mixer.
  if (const std::vector<uint32_t> blended = verifier.avatars_with_blended_frames(); !blended.empty() && !g_interrupted) {
    for (std::size_t first = 0; first < blended.size(); first += kStateRequestAvatars) {
      proto::ControlRequest state;
      state.type = proto::RequestType::kState;
      state.avatars.all = false;
      for (std::size_t k = first; k < std::min(blended.size(), first + kStateRequestAvatars); ++k)
        state.avatars.names.push_back(std::to_string(blended[k]));
      // Frames that arrive meanwhile are newer than the held ones: not needed.
      nlohmann::json reply;  // stays null (check_blended: a failure) if the server does not answer
      if ((*s)->conn.send_request(state))
        if (auto r = (*s)->conn.await_reply("state", 5000ms, [](const Message&) {})) reply = std::move(*r);
      verifier.check_blended(reply);
    }
  }
  const VerifyReport rep = verifier.finish(o.frames);
  if (o.json) std::cout << rep.to_json().dump() << "\n";
  else std::cout << rep.to_text();
  return rep.passed ? kExitOk : kExitCheckFailed;
}

// ---- watch -----------------------------------------------------------------

struct WatchOptions {
  StreamOptions stream;
  std::vector<std::string> decompose;
  double seconds = 0;  // 0: until Ctrl-C
  bool udp = false;
  UdpPlayoutOptions udp_playout;
};

// The paper's decomposition of each named joint's world matrix, one line
// each; `lines` counts them (the redraw moves up that many).
std::string decompose_lines(const AvatarView& v, const std::vector<std::string>& joints, bool tty, int& lines) {
  std::string out;
  if (!v.has_joint_models) return out;
  for (const std::string& joint : joints) {
    for (std::size_t j = 0; j < v.skeleton.joints.size(); ++j) {
      if (v.skeleton.nodes[v.skeleton.joints[j].node].name != joint) continue;
      const anim::Transform t = anim::decompose(v.joint_models[j]);
      out += fmt::format("    {:<16} t ({:7.3f} {:7.3f} {:7.3f})  r ({:6.3f} {:6.3f} {:6.3f} {:6.3f})  s ({:5.3f} {:5.3f} {:5.3f}){}\n",
                         joint, t.translation.x, t.translation.y, t.translation.z, t.rotation.x, t.rotation.y,
                         t.rotation.z, t.rotation.w, t.scale.x, t.scale.y, t.scale.z, tty ? "\x1b[K" : "");
      ++lines;
    }
  }
  return out;
}

// watch --udp: the same line per avatar from the UDP playout (frames
// completed, what the jitter buffer lost or got late, its playout delay, the
// longest stall, datagram kbit/s), the pose shown at the tick rate.
int run_watch_udp(const WatchOptions& o, const proto::ControlRequest& sub) {
  auto u = open_udp_stream(o.stream, sub, o.udp_playout, nullptr);
  if (!u) return stream_error(u.error());
  UdpPlayback& p = *u->playback;
  const auto deadline = o.seconds > 0 ? Clock::now() + std::chrono::duration_cast<Clock::duration>(Seconds(o.seconds))
                                      : Clock::time_point::max();
  struct Seen { uint64_t frames = 0, bytes = 0; };
  std::map<uint32_t, Seen> seen;  // at the last line
  const bool tty = ::isatty(1);
  Micros next_play{0}, next_print = std::chrono::seconds(1);
  int printed_lines = 0;
  while (!g_interrupted && Clock::now() < deadline) {
    const Micros now = p.now();
    p.receive(now);
    if (now >= next_play) {
      next_play = now + p.tick_period();
      p.play(now);
    }
    if (now < next_print) {
      std::this_thread::sleep_for(1ms);
      continue;
    }
    next_print += std::chrono::seconds(1);
    std::string out;
    if (tty && printed_lines) out += fmt::format("\x1b[{}A", printed_lines);  // redraw in place
    printed_lines = 0;
    for (auto& [id, a] : p.avatars()) {
      const JitterCounters& c = a.buffer->counters();
      Seen& was = seen[id];
      out += fmt::format("{:<14} fps {:5.1f}  lost {:4}  late {:3}  delay {:5.1f} ms  stall {:5.0f} ms  {:8.1f} kbit/s udp{}\n",
                         a.view->skeleton.avatar_name, double(a.frames - was.frames), c.lost, c.late,
                         double(c.playout_delay_mean.count()) / 1000, a.longest_stall_ms,
                         double(a.bytes - was.bytes) * 8 / 1000, tty ? "\x1b[K" : "");
      ++printed_lines;
      out += decompose_lines(*a.view, o.decompose, tty, printed_lines);
      was = {a.frames, a.bytes};
    }
    std::cout << out << std::flush;
  }
  return kExitOk;
}

int run_watch(const WatchOptions& o) {
  const auto sub = subscribe_request(o.stream);
  if (!sub) return usage_error(sub.error());
  if (o.udp) {
    if (auto why = udp_refusal(*sub)) return usage_error(*why);
    return run_watch_udp(o, *sub);
  }
  const auto start = Clock::now();
  const auto deadline = o.seconds > 0 ? start + std::chrono::duration_cast<Clock::duration>(Seconds(o.seconds)) : Clock::time_point::max();
  Backoff backoff;
  auto s = open_stream_retrying(o.stream, *sub, backoff, deadline);
  if (!s) return stream_error(s.error());
  const int hz = (*s)->welcome.tick_hz;
  StreamVerifier verifier(hz, o.stream.divisor, {});
  struct Window { uint64_t frames = 0, bytes = 0; };
  std::map<uint32_t, Window> window;
  const bool tty = ::isatty(1);
  auto next_print = start + 1s;
  int printed_lines = 0;
  while (!g_interrupted && Clock::now() < deadline) {
    auto m = (*s)->conn.read(100ms);
    if (!m && m.error().code != ClientErrorCode::kTimeout) {
      if (!o.stream.reconnect || !is_connection_lost(m.error().code)) return stream_error(m.error());
      std::cerr << "posecast-client: connection lost: " << m.error().message << "\n";
      s = open_stream_retrying(o.stream, *sub, backoff, deadline);
      if (!s) return g_interrupted ? kExitOk : stream_error(s.error());
      verifier.begin_epoch();
      continue;
    }
    if (m) {
      if (auto id = verifier.on_message(*m, Clock::now())) {
        window[*id].frames++;
        window[*id].bytes += m->body.size() + proto::kHeaderBytes;
      }
    }
    if (Clock::now() < next_print) continue;
    next_print += 1s;
    const VerifyReport rep = verifier.finish(0);
    std::string out;
    if (tty && printed_lines) out += fmt::format("\x1b[{}A", printed_lines);  // redraw in place
    printed_lines = 0;
    for (const auto& r : rep.avatars) {
      const Window w = window[r.id];
      out += fmt::format("{:<14} fps {:5.1f}  gaps {:3}  jitter p99 {:6.2f} ms  {:8.1f} kbit/s{}\n", r.name, double(w.frames),
                         r.gaps, r.jitter_p99_ms, double(w.bytes) * 8 / 1000, tty ? "\x1b[K" : "");
      ++printed_lines;
      if (const AvatarView* v = verifier.decoder().find(r.id)) out += decompose_lines(*v, o.decompose, tty, printed_lines);
      window[r.id] = {};
    }
    verifier.clear_jitter_samples();  // jitter p99 per one-second window
    std::cout << out << std::flush;
  }
  return kExitOk;
}

// ---- render ----------------------------------------------------------------

struct RenderOptions {
  StreamOptions stream;
  std::string offline_file;  // positional: render from a file
  std::string file;          // --file: fit to the whole clip, mesh source
  std::string clip = "0";
  double time = 0;
  bool ascii = false, once = false, mesh = false;
  std::string png, view = "front", size;
  int frames = 1;
  double seconds = 0;
  bool udp = false;
  UdpPlayoutOptions udp_playout;
};

// Bounds of the joints (and mesh) over every clip of a file, so a view fitted
// to them never jumps.
ViewBounds whole_clip_bounds(LocalReference& ref, View view) {
  ViewBounds b;
  const std::size_t clips = std::max<std::size_t>(ref.clip_count(), 1);
  for (std::size_t c = 0; c < clips; ++c) {
    const float d = ref.clip_count() ? ref.skin().clips[c].duration : 0.0f;
    for (int i = 0; i <= 48; ++i) {
      const anim::SkeletonPose& p = ref.sample(int(c), d * float(i) / 48);
      for (std::size_t j = 0; j < ref.skeleton().joint_count(); ++j) {
        const anim::Mat34& m = p.models[ref.skeleton().joint_nodes[j]];
        b.add(project(view, {m(0, 3), m(1, 3), m(2, 3)}));
      }
    }
  }
  return b;
}

class Renderer {
 public:
  Renderer(const RenderOptions& o, View view, int w, int h) : o_(o), view_(view), w_(w), h_(h), tty_(::isatty(1)) {}
  ~Renderer() { leave(); }

  void enter() {
    if (o_.ascii && tty_ && !o_.once) std::cout << "\x1b[?1049h\x1b[?25l" << std::flush, alt_ = true;
  }
  void leave() {
    if (alt_) std::cout << "\x1b[?25h\x1b[?1049l" << std::flush, alt_ = false;
  }
  void set_bounds(const ViewBounds& b) { fixed_ = true, bounds_ = b; }

  // Draws one frame; returns false on a write error.
  bool draw(const PoseDrawing& d, const std::string& status, int index) {
    if (!fixed_) {  // fitted to what has been seen so far, growing only
      for (const auto& p : d.joints) bounds_.add(project(view_, p));
    }
    if (o_.ascii) {
      const Viewport vp = Viewport::fit(bounds_, w_, h_, kCellAspect);
      const std::string frame = render_ascii(d, view_, vp).to_string();
      if (alt_) std::cout << "\x1b[H" << frame << "\n" << status << "\x1b[J" << std::flush;
      else std::cout << frame << "\n" << status << "\n\n" << std::flush;
      return true;
    }
    const Viewport vp = Viewport::fit(bounds_, w_, h_, 1.0f);
    const Image img = render_png(d, view_, vp);
    const std::string path = o_.frames > 1 ? fmt::format(fmt::runtime(printf_to_fmt(o_.png)), index) : o_.png;
    if (!img.write_png(path)) {
      std::cerr << "posecast-client: cannot write " << path << "\n";
      return false;
    }
    std::cerr << "wrote " << path << "\n";
    return true;
  }

  // out_%04d.png -> out_{:04d}.png
  static std::string printf_to_fmt(const std::string& p) {
    const auto pct = p.find('%');
    const auto d = p.find('d', pct);
    if (pct == std::string::npos || d == std::string::npos) return p;
    return p.substr(0, pct) + "{:" + p.substr(pct + 1, d - pct - 1) + "d}" + p.substr(d + 1);
  }

 private:
  const RenderOptions& o_;
  View view_;
  int w_, h_;
  bool tty_, alt_ = false, fixed_ = false;
  ViewBounds bounds_;
};

// render --udp: the first avatar subscribed as the jitter buffer plays it,
// one pose per send interval (ASCII in a terminal: each one; else as the
// TCP path: about one a second, or --frames PNGs).
int run_render_udp(const RenderOptions& o, const proto::ControlRequest& sub, Renderer& renderer, PoseDrawing& drawing,
                   const LocalReference* ref) {
  auto u = open_udp_stream(o.stream, sub, o.udp_playout, nullptr);
  if (!u) return stream_error(u.error());
  UdpPlayback& p = *u->playback;
  UdpAvatarPlayout& a = p.avatars().at(u->sub->avatars.front());
  const AvatarView& v = *a.view;
  drawing.joint_parents = joint_parents(v.skeleton);
  renderer.enter();
  const auto start = Clock::now();
  auto last_plain = Clock::time_point{};
  Micros next_play{0};
  int drawn = 0;
  while (!g_interrupted) {
    if (o.seconds > 0 && Clock::now() - start > std::chrono::duration<double>(o.seconds)) break;
    const Micros now = p.now();
    p.receive(now);
    if (now < next_play) {
      std::this_thread::sleep_for(1ms);
      continue;
    }
    next_play = now + p.tick_period() * p.divisor();
    p.play(now);
    if (a.last.kind == Playout::Kind::kEmpty || !v.has_joint_models) continue;
    if (!o.ascii || ::isatty(1) || o.once || Clock::now() - last_plain >= 1s) {
      last_plain = Clock::now();
      set_joints(drawing, v.joint_models);
      if (o.mesh) set_skinned_mesh(drawing, *ref->skin().mesh, v.palette);
      if (a.world) place_at_world(drawing, *a.world);  // the newest frame's, PROTOCOL.md §6
      const char* kind = a.last.kind == Playout::Kind::kInterpolated   ? "interpolated"
                         : a.last.kind == Playout::Kind::kExtrapolated ? "extrapolated"
                                                                       : "held";
      const std::string status = fmt::format("{}  udp seq {}..{}  {}  lost {}  (Ctrl-C to quit)", v.skeleton.avatar_name,
                                             a.last.from, a.last.to, kind, a.buffer->counters().lost);
      if (!renderer.draw(drawing, status, drawn)) return kExitUsage;
      ++drawn;
      if (o.once || (!o.ascii && drawn >= o.frames)) break;
    }
  }
  renderer.leave();
  return kExitOk;
}

int run_render(const RenderOptions& o) {
  if (o.ascii == !o.png.empty()) return usage_error("render needs exactly one of --ascii or --png OUT.png");
  if (o.frames > 1 && o.png.find('%') == std::string::npos && !o.png.empty())
    return usage_error("--frames N with --png needs a pattern such as out_%04d.png");
  View view;
  if (!parse_view(o.view, view)) return usage_error("--view must be front, side, top or three-quarter");
  int w = o.ascii ? 80 : 640, h = o.ascii ? 40 : 480;
  if (!o.size.empty() && !parse_size(o.size, w, h)) return usage_error("--size must be WxH, e.g. 80x40");
  const std::string file = !o.offline_file.empty() ? o.offline_file : o.file;
  std::optional<LocalReference> ref;
  if (!file.empty()) {
    auto r = LocalReference::load(file);
    if (!r) return usage_error(r.error());
    ref = std::move(*r);
  }
  if (o.mesh && (!ref || !ref->skin().mesh)) return usage_error("--mesh needs --file with a skinned mesh");
  Renderer renderer(o, view, w, h);
  if (ref) renderer.set_bounds(whole_clip_bounds(*ref, view));
  PoseDrawing drawing;

  if (!o.offline_file.empty()) {  // the locally sampled pose
    const int clip = ref->clip_count() ? anim::find_clip(ref->asset(), o.clip) : -1;
    if (ref->clip_count() && clip < 0) return usage_error(fmt::format("{}: no clip \"{}\"", file, o.clip));
    const anim::Skeleton& sk = ref->skeleton();
    drawing.joint_parents = joint_parents(sk.parents, sk.node_joint, sk.joint_nodes);
    for (int f = 0; f < std::max(o.frames, 1); ++f) {
      const double t = o.time + f / 30.0;
      const float d = clip >= 0 ? ref->skin().clips[clip].duration : 0.0f;
      const anim::SkeletonPose& p = ref->sample(clip, anim::wrap_time(t, d, anim::WrapMode::kLoop));
      std::vector<anim::Mat34> joint_models(sk.joint_count());
      for (std::size_t j = 0; j < sk.joint_count(); ++j) joint_models[j] = p.models[sk.joint_nodes[j]];
      set_joints(drawing, joint_models);
      if (o.mesh) set_skinned_mesh(drawing, *ref->skin().mesh, p.palette);
      if (!renderer.draw(drawing, fmt::format("{} clip {} t {:.3f} s", file, o.clip, t), f)) return kExitUsage;
    }
    return kExitOk;
  }

  const auto sub = subscribe_request(o.stream);
  if (!sub) return usage_error(sub.error());
  if (o.udp) {
    if (auto why = udp_refusal(*sub)) return usage_error(*why);
    return run_render_udp(o, *sub, renderer, drawing, ref ? &*ref : nullptr);
  }
  auto s = open_stream(o.stream, *sub, Millis(int64_t(o.stream.timeout_s * 1000)));
  if (!s) return stream_error(s.error());
  StreamDecoder decoder;
  const uint32_t target = (*s)->avatars.front();  // the first avatar subscribed
  renderer.enter();
  const auto start = Clock::now();
  auto last_plain = Clock::time_point{};
  int drawn = 0;
  while (!g_interrupted) {
    if (o.seconds > 0 && Clock::now() - start > std::chrono::duration<double>(o.seconds)) break;
    auto m = (*s)->conn.read(100ms);
    if (!m) {
      if (m.error().code == ClientErrorCode::kTimeout) continue;
      renderer.leave();
      return stream_error(m.error());
    }
    auto f = decoder.handle(*m);
    if (!f) {
      renderer.leave();
      return stream_error(f.error());
    }
    if (!*f || (*f)->header.avatar_id != target || !(*f)->avatar->has_joint_models) continue;
    // Without a terminal, print about one frame a second rather than every tick.
    if (!o.ascii || ::isatty(1) || o.once || Clock::now() - last_plain >= 1s) {
      last_plain = Clock::now();
      const AvatarView& v = *(*f)->avatar;
      if (drawing.joint_parents.empty()) drawing.joint_parents = joint_parents(v.skeleton);
      set_joints(drawing, v.joint_models);
      if (o.mesh) set_skinned_mesh(drawing, *ref->skin().mesh, v.palette);
      std::string status = fmt::format("{}  seq {}  tick {}  clip {}  t {:.3f} s", v.skeleton.avatar_name, v.last.sequence,
                                       v.last.tick, v.last.clip, v.last.sample_time);
      if (v.last.root_moved()) {  // PROTOCOL.md §6: the in-place pose at its world transform, the camera following
        place_at_world(drawing, v.last.world);
        status += fmt::format("  world ({:.2f}, {:.2f}) m yaw {:.0f} deg", v.last.world.translation.x, v.last.world.translation.z,
                              v.last.world.yaw * 180 / anim::kPi);
      }
      status += "   (Ctrl-C to quit)";
      if (!renderer.draw(drawing, status, drawn)) return kExitUsage;
      ++drawn;
      if (o.once || (!o.ascii && drawn >= o.frames)) break;
    }
  }
  renderer.leave();
  return kExitOk;
}

}  // namespace

void add_stream_commands(CLI::App& app, int& exit_code) {
  ::signal(SIGINT, on_sigint);
  ::signal(SIGPIPE, SIG_IGN);

  auto vo = std::make_shared<VerifyOptions>();
  auto* verify = app.add_subcommand("verify", "Receive N frames per avatar and check the stream (exit 0 pass, 1 fail, 2 error)");
  add_stream_options(verify, vo->stream);
  add_reconnect_flag(verify, vo->stream);
  verify->add_option("--frames", vo->frames, "Frames per avatar")->check(CLI::Range(1, 1000000))->capture_default_str();
  verify->add_option("--against", vo->against, "glTF file to sample locally and compare with");
  verify->add_option("--skin", vo->skin, "Skin of --against")->capture_default_str();
  verify->add_option("--timeout", vo->timeout_s, "Seconds to wait for the frames (default: 2x their duration + 5)");
  verify->add_flag("--json", vo->json, "Print the summary as one JSON object");
  verify->add_option("--max-gaps", vo->t.max_gaps, "Missing frames allowed per avatar")->capture_default_str();
  verify->add_option("--max-tick-skips", vo->t.max_tick_skips, "Server ticks skipped allowed")->capture_default_str();
  verify->add_option("--max-jitter-mean-ms", vo->t.max_jitter_mean_ms, "Arrival jitter mean (default: period/4)");
  verify->add_option("--max-jitter-p99-ms", vo->t.max_jitter_p99_ms, "Arrival jitter p99 (default: one period)");
  verify->add_option("--max-rotation-deg", vo->t.max_rotation_deg, "vs --against (default 0.01 for TRS_Q, else 0.001)");
  verify->add_option("--max-translation-mm", vo->t.max_translation_mm, "vs --against (default: the TRS_Q step, else 0.01)");
  verify->add_option("--max-matrix-error", vo->t.max_matrix_error, "vs --against (default 1e-3 for TRS_Q, else 1e-4)");
  add_udp_options(verify, vo->udp, vo->udp_playout);
  verify->callback([vo, &exit_code] { exit_code = run_verify(*vo); });

  auto wo = std::make_shared<WatchOptions>();
  auto* watch = app.add_subcommand("watch", "Print a live status line per avatar (fps, gaps, jitter, kbit/s)");
  add_stream_options(watch, wo->stream);
  add_reconnect_flag(watch, wo->stream);
  watch->add_option("--decompose", wo->decompose, "Joints whose decomposed TRS to show (comma-separated)")->delimiter(',');
  watch->add_option("--seconds", wo->seconds, "Stop after this long (default: until Ctrl-C)");
  add_udp_options(watch, wo->udp, wo->udp_playout);
  watch->callback([wo, &exit_code] { exit_code = run_watch(*wo); });

  auto ro = std::make_shared<RenderOptions>();
  auto* render = app.add_subcommand("render", "Draw the pose as ASCII or PNG, live from a server or from FILE");
  add_stream_options(render, ro->stream);
  render->add_option("FILE", ro->offline_file, "Render the pose sampled from this glTF instead of a server");
  render->add_flag("--ascii", ro->ascii, "Draw in the terminal");
  render->add_option("--png", ro->png, "Write PNG (a pattern like out_%04d.png with --frames)");
  render->add_option("--view", ro->view, "front | side | top | three-quarter")->capture_default_str();
  render->add_option("--size", ro->size, "WxH in characters (ASCII, default 80x40) or pixels (PNG, 640x480)");
  render->add_option("--file", ro->file, "glTF of the streamed avatar: fit the view to its clips, mesh for --mesh");
  render->add_option("--clip", ro->clip, "With FILE: clip name or index")->capture_default_str();
  render->add_option("--time", ro->time, "With FILE: time in seconds")->capture_default_str();
  render->add_option("--frames", ro->frames, "Frames to draw (PNG) or to sample from FILE at 30 Hz")->check(CLI::Range(1, 100000));
  render->add_flag("--once", ro->once, "Draw a single frame and exit");
  render->add_flag("--mesh", ro->mesh, "Also draw the skinned mesh (needs --file or FILE)");
  render->add_option("--seconds", ro->seconds, "Stop after this long (live ASCII)");
  add_udp_options(render, ro->udp, ro->udp_playout);
  render->callback([ro, &exit_code] { exit_code = run_render(*ro); });
}

}  // namespace posecast::client
