#include "server/udp_channel.h"

#include <cerrno>
#include <random>

#include <boost/asio/buffer.hpp>
#include <boost/asio/ip/address.hpp>
#include <fmt/format.h>

#include "proto/framing.h"
#include "proto/pose_frame.h"
#include "server/log.h"

namespace posecast::server {

namespace asio = boost::asio;
using asio::ip::udp;

namespace {

// Datagrams an impaired client's link holds at once: 2 s of 30 Hz frames of
// 8 avatars in flight (tests use a few avatars and delays under 1 s).
constexpr std::size_t kImpairedQueue = 512;

uint64_t random_token() {
  std::random_device rd;
  uint64_t t = 0;
  while (t == 0) t = (uint64_t(rd()) << 32) | rd();  // 0 marks "no token" in the shared encoded bytes
  return t;
}

}  // namespace

UdpChannel::Client::Client(const std::shared_ptr<Peer>& p, uint64_t token) : key(p.get()), peer(p), acks(token) {
  for (std::size_t i = 0; i < 8; ++i) token_bytes[i] = std::byte(uint8_t(token >> (8 * i)));
}

UdpChannel::UdpChannel(asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats)
    : io_(io), avatars_(avatars), stats_(stats), socket_(io), frames_(avatars.size()), release_timer_(io) {}

tl::expected<uint16_t, std::string> UdpChannel::open(const std::string& bind, uint16_t port) {
  // One helper reports every failing step (STYLE 21).
  auto fail = [&](const boost::system::error_code& ec, const char* what) {
    boost::system::error_code ignored;
    socket_.close(ignored);
    return tl::unexpected(fmt::format("UDP port {}: {}: {}", port, what, ec.message()));
  };
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(bind, ec);
  if (ec) return fail(ec, "bind address");
  const udp::endpoint at(address, port);
  socket_.open(at.protocol(), ec);
  if (ec) return fail(ec, "open");
  socket_.bind(at, ec);
  if (ec) return fail(ec, "bind");
  socket_.non_blocking(true, ec);
  if (ec) return fail(ec, "non_blocking");
  port_ = socket_.local_endpoint(ec).port();
  if (ec) return fail(ec, "local_endpoint");
  return port_;
}

void UdpChannel::start() {
  started_ = std::chrono::steady_clock::now();
  if (socket_.is_open()) receive();
}

netsim::Micros UdpChannel::impaired_now() const {
  return std::chrono::duration_cast<netsim::Micros>(std::chrono::steady_clock::now() - started_);
}

void UdpChannel::close() {
  boost::system::error_code ignored;
  release_timer_.cancel();
  socket_.close(ignored);
  clients_.clear();
  tokens_.clear();
}

uint64_t UdpChannel::token_for(Peer& peer) {
  if (const auto it = tokens_.find(&peer); it != tokens_.end()) {
    const auto c = clients_.find(it->second);
    if (c != clients_.end() && c->second->peer.lock().get() == &peer) return it->second;
    tokens_.erase(it);  // a peer that left, whose address was reused
  }
  std::shared_ptr<Peer> held = peer.shared_peer();
  if (!held) return 0;
  uint64_t token = random_token();
  while (clients_.count(token)) token = random_token();
  auto client = std::make_unique<Client>(held, token);
  if (impairment_.active())
    client->link = std::make_unique<netsim::ImpairedLink>(impairment_, kImpairedQueue, proto::kMaxDatagramBytes);
  clients_.emplace(token, std::move(client));
  tokens_[&peer] = token;
  return token;
}

void UdpChannel::track(uint64_t token, AvatarSim& avatar) {
  const auto c = clients_.find(token);
  if (c == clients_.end()) return;
  c->second->acks.track(avatar.id());
  if (frames_.size() < avatars_.size()) frames_.resize(avatars_.size());  // see on_fanout
  AvatarFrames& f = frames_[avatar.id()];
  if (!f.encoder) {
    f.encoder = std::make_unique<proto::UdpAvatarEncoder>(avatar.layout());
    f.nodes.resize(avatar.layout().node_count);
  }
}

void UdpChannel::forget(uint32_t avatar_id) {
  if (avatar_id < frames_.size()) frames_[avatar_id] = AvatarFrames{};
}

void UdpChannel::on_fanout() {
  // A relay adds avatars at run time (on this thread); their entries start empty.
  if (frames_.size() < avatars_.size()) frames_.resize(avatars_.size());
  for (std::size_t i = 0; i < frames_.size(); ++i) {
    AvatarFrames& f = frames_[i];
    f.fresh = false;
    if (!f.encoder || !avatars_[i]) continue;
    const SharedFrame* frame = avatars_[i]->io_latest()[std::size_t(StreamKind::kTrsQ)];
    if (frame == nullptr || frame->interpolated() || frame->bytes().size() < proto::kHeaderBytes ||
        (f.has_frame && frame->sequence() == f.sequence))
      continue;
    const std::span<const std::byte> body = frame->bytes().subspan(proto::kHeaderBytes);
    const auto h = proto::decode_pose_quantized(f.encoder->layout(), body, f.nodes);
    if (!h) continue;  // our own encoder's frame: cannot fail
    f.encoder->set_frame({.avatar_id = h->avatar_id, .sequence = h->sequence, .tick = h->tick, .clip = h->clip,
                          .sample_time = h->sample_time, .flags = h->flags, .world = h->world},
                         f.nodes);
    f.sequence = h->sequence;
    f.has_frame = f.fresh = true;
  }
  for (auto it = clients_.begin(); it != clients_.end();) {
    const std::shared_ptr<Peer> peer = it->second->peer.lock();
    if (!peer || peer->closed()) {
      // Its entry, unless a newer peer at the same address has taken it over.
      if (const auto t = tokens_.find(it->second->key); t != tokens_.end() && t->second == it->first) tokens_.erase(t);
      it = clients_.erase(it);
      continue;
    }
    Client& c = *it->second;
    if (c.endpoint) {
      peer->subscriptions().for_each_udp([&](AvatarSim& a, uint32_t divisor) {
        AvatarFrames& f = frames_[a.id()];
        if (!f.fresh || f.sequence % divisor != 0) return;
        send(c, f.encoder->frame_for(c.acks.acked(a.id())));
      });
      flush();
    }
    ++it;
  }
  if (impairment_.active()) release_due();
}

void UdpChannel::send(Client& c, const proto::EncodedFrame& frame) {
  for (std::span<const std::byte> d : frame.ranges) {
    if (c.link) {  // tests: the datagram as sent, into the client's simulated path
      std::copy(d.begin(), d.end(), impaired_.begin());
      std::copy(c.token_bytes.begin(), c.token_bytes.end(), impaired_.begin() + proto::kTokenOffset);
      c.link->put(std::span(impaired_.data(), d.size()), impaired_now());
      continue;
    }
    if (batched_ == kSendBatch) flush();
    // The shared bytes with this client's token in place of their zeros.
    std::array<iovec, 3>& parts = batch_parts_[batched_];
    parts[0] = {const_cast<std::byte*>(d.data()), proto::kTokenOffset};
    parts[1] = {c.token_bytes.data(), c.token_bytes.size()};
    parts[2] = {const_cast<std::byte*>(d.data() + proto::kTokenOffset + 8), d.size() - proto::kTokenOffset - 8};
    msghdr& m = batch_[batched_].msg_hdr;
    m = {};
    m.msg_name = c.endpoint->data();
    m.msg_namelen = socklen_t(c.endpoint->size());
    m.msg_iov = parts.data();
    m.msg_iovlen = parts.size();
    ++batched_;
  }
  stats_.udp_frames_sent.fetch_add(1, std::memory_order_relaxed);
}

void UdpChannel::flush() {
  std::size_t at = 0, sent = 0;
  while (at < batched_) {
    const int n = ::sendmmsg(socket_.native_handle(), batch_.data() + at, unsigned(batched_ - at), MSG_DONTWAIT);
    if (n < 0 && (errno == EAGAIN || errno == EWOULDBLOCK)) break;  // the socket buffer is full: the rest is dropped
    if (n <= 0) {  // an error for this datagram (an ICMP report of an earlier send): it is dropped, not the rest
      ++at;
      continue;
    }
    for (std::size_t i = at; i < at + std::size_t(n); ++i) {
      std::size_t bytes = 0;
      for (const iovec& v : batch_parts_[i]) bytes += v.iov_len;
      stats_.udp_bytes_sent.fetch_add(bytes, std::memory_order_relaxed);
    }
    at += std::size_t(n);
    sent += std::size_t(n);
  }
  stats_.udp_datagrams_sent.fetch_add(sent, std::memory_order_relaxed);
  stats_.udp_send_dropped.fetch_add(batched_ - sent, std::memory_order_relaxed);
  batched_ = 0;
}

template <typename Buffers>
void UdpChannel::send_datagram(Client& c, const Buffers& parts, std::size_t size) {
  boost::system::error_code ec;
  socket_.send_to(parts, *c.endpoint, 0, ec);
  if (ec) {
    stats_.udp_send_dropped.fetch_add(1, std::memory_order_relaxed);  // would block, or an ICMP error reported late
    return;
  }
  stats_.udp_datagrams_sent.fetch_add(1, std::memory_order_relaxed);
  stats_.udp_bytes_sent.fetch_add(size, std::memory_order_relaxed);
}

void UdpChannel::release_due() {
  const netsim::Micros now = impaired_now();
  netsim::Micros next = netsim::Micros::max();
  for (auto& [token, c] : clients_) {
    if (!c->link) continue;
    while (const std::size_t n = c->link->take(now, impaired_))
      if (c->endpoint) send_datagram(*c, asio::buffer(impaired_.data(), n), n);
    next = std::min(next, c->link->next_due());
  }
  if (next == netsim::Micros::max()) return;
  // Re-armed at every fan-out and release: the earliest datagram queued.
  release_timer_.expires_at(started_ + next);
  release_timer_.async_wait([this](const boost::system::error_code& ec) {
    if (!ec && socket_.is_open()) release_due();
  });
}

void UdpChannel::receive() {
  socket_.async_receive_from(asio::buffer(rx_), sender_, [this](const boost::system::error_code& ec, std::size_t n) {
    if (ec == asio::error::operation_aborted || !socket_.is_open()) return;
    if (!ec) on_datagram(n);  // other errors (an ICMP report for an earlier send): keep receiving
    receive();
  });
}

void UdpChannel::on_datagram(std::size_t size) {
  stats_.udp_datagrams_received.fetch_add(1, std::memory_order_relaxed);
  auto drop = [&](std::atomic<uint64_t>& counter) { counter.fetch_add(1, std::memory_order_relaxed); };
  if (size > proto::kMaxDatagramBytes || !proto::decode(std::span<const std::byte>(rx_.data(), size), ack_))
    return drop(stats_.udp_malformed);
  const auto it = clients_.find(ack_.token);
  if (it == clients_.end()) return drop(stats_.udp_wrong_token);
  switch (it->second->acks.accept(ack_)) {
    case proto::UdpClientAcks::Verdict::kAccepted: it->second->endpoint = sender_; return;
    case proto::UdpClientAcks::Verdict::kWrongToken: return drop(stats_.udp_wrong_token);
    case proto::UdpClientAcks::Verdict::kReplayed: return drop(stats_.udp_replayed);
  }
}

}  // namespace posecast::server
