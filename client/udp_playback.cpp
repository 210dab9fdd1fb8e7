#include "client/udp_playback.h"

#include <cstdio>

#include <boost/asio/ip/address.hpp>

namespace posecast::client {

namespace {

namespace asio = boost::asio;
using asio::ip::udp;
using Clock = std::chrono::steady_clock;

constexpr std::size_t kImpairedQueue = 4096;  // datagrams the simulator holds: seconds of several avatars
// Acks go out as frames arrive (at most this often) and, before the first
// frame, at the slower rate that keeps the endpoint bound.
constexpr Micros kAckInterval{10000}, kHelloInterval{100000};

ClientError bad_reply(std::string what) { return ClientError{ClientErrorCode::kBadReply, std::move(what)}; }

}  // namespace

void UdpAvatarPlayout::remember(const proto::PoseDatagramHeader& h, uint32_t step) {
  step_ = step;
  const bool blended = (h.flags & proto::kPoseFlagBlended) != 0;
  // A root-moved frame's pose is in place (PROTOCOL.md §6): not its clip as sampled.
  const bool root_moved = (h.flags & proto::kPoseFlagRootMoved) != 0;
  frames_[(h.sequence / step) % frames_.size()] = {.used = true, .sampled = !blended && !root_moved && h.clip != proto::kLiveClip,
                                                   .sequence = h.sequence, .clip = h.clip};
}

std::optional<uint16_t> UdpAvatarPlayout::checkable_clip(const Playout& p) const {
  const FrameInfo& a = frames_[(p.from / step_) % frames_.size()];
  const FrameInfo& b = frames_[(p.to / step_) % frames_.size()];
  if (!a.used || !b.used || a.sequence != p.from || b.sequence != p.to || !a.sampled || !b.sampled || a.clip != b.clip)
    return std::nullopt;
  return a.clip;
}

UdpPlayback::UdpPlayback(uint64_t token, const netsim::ImpairmentSpec& spec)
    : socket_(io_), spec_(spec), link_(spec, kImpairedQueue, proto::kMaxDatagramBytes + 1), receiver_(token),
      rx_(proto::kMaxDatagramBytes + 1) {}

ClientResult<std::unique_ptr<UdpPlayback>> UdpPlayback::open(const UdpSession& session, const UdpPlayoutOptions& options,
                                                             const LocalReference* reference, Millis setup) {
  const auto u = session.reply.find("udp");
  if (u == session.reply.end() || !u->is_object() || !(*u)["port"].is_number_unsigned() || !(*u)["token"].is_string())
    return ClientFail(bad_reply("subscribe: the reply has no \"udp\" object with a port and a token"));
  const uint64_t port = (*u)["port"].get<uint64_t>();
  if (port == 0 || port > 65535) return ClientFail(bad_reply("subscribe: the UDP port is not a port"));
  unsigned long long token = 0;
  const std::string token_text = (*u)["token"].get<std::string>();
  if (token_text.size() != 16 || token_text.find_first_not_of("0123456789abcdefABCDEF") != std::string::npos ||
      std::sscanf(token_text.c_str(), "%16llx", &token) != 1)
    return ClientFail(bad_reply("subscribe: the UDP token is not 16 hex digits"));
  const auto spec = netsim::parse_impairment(options.impair);
  if (!spec) return ClientFail(bad_reply(spec.error()));  // checked by the option already

  std::unique_ptr<UdpPlayback> p(new UdpPlayback(token, *spec));
  p->tick_period_ = Micros(1000000 / std::max<int>(1, session.welcome.tick_hz));
  p->divisor_ = std::max<uint32_t>(1, session.divisor);
  // The SKELETONs follow the reply on the session.
  const auto setup_deadline = Clock::now() + setup;
  while (p->playouts_.size() < session.avatars.size()) {
    const auto left = std::chrono::duration_cast<Millis>(setup_deadline - Clock::now());
    if (left.count() <= 0) return ClientFail(ClientError{ClientErrorCode::kTimeout, "timeout waiting for the SKELETONs"});
    auto m = session.conn.read(left);
    if (!m) return ClientFail(std::move(m.error()));
    if (m->type != proto::MessageType::kSkeleton) continue;
    proto::SkeletonMessage sk;  // for its id: the decoder keeps the views by id
    if (auto d = proto::decode(m->body, sk); !d) return ClientFail(protocol_error("bad SKELETON", d.error()));
    if (auto d = p->skeletons_.handle(*m); !d) return ClientFail(std::move(d.error()));
    AvatarView* view = p->skeletons_.find(sk.avatar_id);
    if (reference) {
      if (auto ok = reference->matches(view->skeleton); !ok) return ClientFail(bad_reply(ok.error()));
    }
    UdpAvatarPlayout& a = p->playouts_[sk.avatar_id];
    a.view = view;
    a.buffer = std::make_unique<JitterBuffer>(
        view->layout.node_count, JitterBufferOptions{.tick_period = p->tick_period_, .sequence_step = p->divisor_,
                                                     .delay = Micros(int64_t(options.jitter_buffer_ms * 1000))});
    if (!a.buffer->valid())
      return ClientFail(bad_reply("--jitter-buffer is longer than the buffer holds (32 send intervals)"));
    p->receiver_.add_avatar(sk.avatar_id, view->layout);
  }

  boost::system::error_code ec;
  p->server_ = udp::endpoint(asio::ip::make_address(session.host, ec), uint16_t(port));
  if (ec) return ClientFail(ClientError{ClientErrorCode::kConnect, "UDP: " + session.host + ": " + ec.message()});
  p->socket_.open(p->server_.protocol(), ec);
  if (!ec) p->socket_.non_blocking(true, ec);
  if (ec) return ClientFail(ClientError{ClientErrorCode::kIo, "UDP socket: " + ec.message()});
  p->start_ = Clock::now();
  p->send_ack();  // binds this socket's endpoint (PROTOCOL.md §12)
  p->last_ack_ = Micros(0);
  return p;
}

Micros UdpPlayback::now() const { return std::chrono::duration_cast<Micros>(Clock::now() - start_); }

void UdpPlayback::send_ack() {
  const std::size_t n = proto::encode(receiver_.make_ack(), ack_).value_or(0);
  boost::system::error_code ec;
  socket_.send_to(asio::buffer(ack_.data(), n), server_, 0, ec);  // a lost ack is one more keyframe
}

std::size_t UdpPlayback::receive(Micros now) {
  boost::system::error_code ec;
  udp::endpoint from;
  for (std::size_t n; (n = socket_.receive_from(asio::buffer(rx_), from, 0, ec)), !ec;)
    if (from == server_) link_.put(std::span(rx_.data(), n), now);
  std::size_t completed = 0;
  while (const std::size_t n = link_.take(now, rx_)) {
    ++counters_.datagrams;
    counters_.bytes += n;
    const auto r = receiver_.receive(std::span(rx_.data(), n));
    using Outcome = proto::UdpReceiver::Outcome;
    if (r.outcome == Outcome::kMalformed || r.outcome == Outcome::kWrongToken || r.outcome == Outcome::kUnknownAvatar) {
      ++counters_.dropped;
      continue;
    }
    const auto it = playouts_.find(r.header.avatar_id);  // the receiver knows only these avatars
    if (it == playouts_.end()) continue;
    UdpAvatarPlayout& a = it->second;
    a.bytes += n;
    (r.header.encoding == proto::Encoding::kDelta ? counters_.deltas : counters_.keyframes)++;
    if (r.outcome != Outcome::kFrame) continue;
    a.buffer->push(r.header.sequence, r.header.tick, r.header.sample_time, r.locals, now);
    a.remember(r.header, divisor_);
    ++a.frames;
    if (r.header.flags & proto::kPoseFlagBlended) ++a.blended;
    a.world = r.header.root_moved() ? std::optional(r.header.world) : std::nullopt;
    ++completed;
  }
  if (completed) any_frame_ = true;
  if ((completed && now - last_ack_ >= kAckInterval) || (!any_frame_ && now - last_ack_ >= kHelloInterval)) {
    send_ack();
    last_ack_ = now;
  }
  return completed;
}

void UdpPlayback::play(Micros now) {
  for (auto& [id, a] : playouts_) {
    a.last = a.buffer->sample(now, a.view->locals);
    if (a.last.kind == Playout::Kind::kEmpty) continue;
    a.view->rebuild_from_locals();
    if (!a.started && a.last.kind == Playout::Kind::kHeld) continue;
    a.started = true;
    if (a.last.kind == Playout::Kind::kHeld) {
      ++a.held;
      const Micros outage_seen_until =
          spec_.outage_start + spec_.outage_duration + spec_.delay + spec_.jitter + a.buffer->delay();
      const bool outage = spec_.outage_duration.count() > 0 && now > spec_.outage_start && a.last_moving < outage_seen_until;
      double& longest = outage ? a.outage_stall_ms : a.longest_stall_ms;
      longest = std::max(longest, double((now - a.last_moving).count()) / 1000);
      continue;
    }
    a.last_moving = now;
  }
}

}  // namespace posecast::client
