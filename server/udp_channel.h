#pragma once
// UdpChannel: pose datagrams to clients (PROTOCOL.md §12), a peer of the TCP
// and WebSocket transports on the same core. Control stays on the client's
// session: a subscribe with "udp": true is a SubscriptionSet subscription
// like any other (the one policy: budgets, one per avatar, its stream kept
// encoding), whose frames leave here instead of through the session.
//
//  * Endpoints are learnt, never given: the subscribed reply hands the client
//    a random 64-bit token; the endpoint of the newest ack datagram carrying
//    that token (and a packet_sequence not seen before) is where its frames
//    go. Nothing is sent to an endpoint before such a datagram arrives from
//    it, nothing is ever sent in answer to a datagram, and what is sent is
//    what the session's subscriptions ask for: no amplification, no
//    redirection by a third party that lacks the token.
//  * Encode once: per avatar one UdpAvatarEncoder takes the TRS_Q frame the
//    tick encoded (the same bytes TCP clients get, read back as integers)
//    and codes it once per baseline age, shared by the clients whose acks
//    agree; each client's token is gathered in at send.
//  * Hostile input: oversized or malformed datagrams, wrong tokens and
//    replayed acks are dropped and counted (ServerStats udp_*).
//  * For tests (--impair): each client's datagrams pass through its own
//    netsim::ImpairedLink (the client's receive-path simulator, same seed),
//    sized when the client is made; a timer sends what falls due. Outage
//    times count from start(). Off by default: sends go straight out.
// I/O thread only. Receives into a fixed member buffer; sends are
// non-blocking (a full socket buffer drops the datagram, counted) and
// batched: a client's datagrams of one fan-out leave in one sendmmsg call
// (Linux), each gathered from the shared bytes and the client's token, so
// the fan-out costs a system call per client as TCP's gathered write does,
// not one per datagram.
#include <sys/socket.h>
#include <sys/uio.h>

#include <array>
#include <cstdint>
#include <memory>
#include <optional>
#include <string>
#include <unordered_map>
#include <vector>

#include <boost/asio/io_context.hpp>
#include <boost/asio/ip/udp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <tl/expected.hpp>

#include "netsim/impairment.h"
#include "proto/udp_sender.h"
#include "server/avatar_sim.h"
#include "server/peer.h"
#include "server/scene_observer.h"
#include "server/server_stats.h"

namespace posecast::server {

class UdpChannel final : public SceneObserver {
 public:
  UdpChannel(boost::asio::io_context& io, std::vector<std::unique_ptr<AvatarSim>>& avatars, ServerStats& stats);
  UdpChannel(const UdpChannel&) = delete;
  UdpChannel& operator=(const UdpChannel&) = delete;

  // Binds bind:port (0: ephemeral); returns the bound port.
  tl::expected<uint16_t, std::string> open(const std::string& bind, uint16_t port);
  // Before start(): impair every client's send path (tests); inactive: none.
  void set_impairment(const netsim::ImpairmentSpec& spec) { impairment_ = spec; }
  bool is_open() const { return socket_.is_open(); }
  uint16_t port() const { return port_; }
  void start();
  void close();

  // The token of this peer's UDP frames, made on its first UDP subscription
  // (0 when the peer cannot be held: not a session).
  uint64_t token_for(Peer& peer);
  // After SubscriptionSet::subscribe(..., udp): the peer's acks for `avatar`
  // count from now on, and the avatar's encoder exists.
  void track(uint64_t token, AvatarSim& avatar);
  // remove_avatar / reload (SceneEditor), a relayed avatar that left
  // (NatsRelay): the avatar's datagram state goes (a reloaded one's layout
  // may differ).
  void forget(uint32_t avatar_id);
  void on_avatar_added(AvatarSim&, const Glb&) override {}
  void on_avatar_replaced(const AvatarSim& old, AvatarSim&, const Glb&) override { forget(old.id()); }
  void on_avatar_removed(const AvatarSim& removed) override { forget(removed.id()); }
  // I/O thread, after SessionRegistry::fan_out (reads io_latest).
  void on_fanout();

 private:
  struct Client {
    const Peer* key;  // its entry in tokens_
    std::weak_ptr<Peer> peer;
    proto::UdpClientAcks acks;
    std::optional<boost::asio::ip::udp::endpoint> endpoint;
    std::array<std::byte, 8> token_bytes{};  // little-endian, gathered into every datagram
    std::unique_ptr<netsim::ImpairedLink> link;  // --impair only
    Client(const std::shared_ptr<Peer>& p, uint64_t token);
  };
  struct AvatarFrames {
    std::unique_ptr<proto::UdpAvatarEncoder> encoder;  // made by the first UDP subscription
    std::vector<proto::QuantizedNode> nodes;
    uint32_t sequence = 0;
    bool has_frame = false, fresh = false;  // fresh: a new frame this fan-out
  };
  void receive();
  void on_datagram(std::size_t size);
  void send(Client& c, const proto::EncodedFrame& frame);
  // Sends what send() batched (one client's); what the socket refuses is
  // dropped and counted.
  void flush();
  template <typename Buffers>
  void send_datagram(Client& c, const Buffers& parts, std::size_t size);
  netsim::Micros impaired_now() const;
  // Sends every impaired datagram due now; waits for the next one.
  void release_due();

  boost::asio::io_context& io_;
  std::vector<std::unique_ptr<AvatarSim>>& avatars_;
  ServerStats& stats_;
  boost::asio::ip::udp::socket socket_;
  uint16_t port_ = 0;
  // One byte over the limit, so an oversized datagram shows as one.
  std::array<std::byte, proto::kMaxDatagramBytes + 1> rx_{};
  boost::asio::ip::udp::endpoint sender_;
  proto::AckDatagram ack_;
  std::unordered_map<uint64_t, std::unique_ptr<Client>> clients_;  // by token
  std::unordered_map<const Peer*, uint64_t> tokens_;
  std::vector<AvatarFrames> frames_;  // by avatar id
  // The batch of one client's datagrams (send, then flush): entries point
  // into the encoders' shared bytes, the client's token and endpoint, all
  // alive until flush() at the end of that client's turn.
  static constexpr std::size_t kSendBatch = 64;
  std::array<mmsghdr, kSendBatch> batch_{};
  std::array<std::array<iovec, 3>, kSendBatch> batch_parts_{};
  std::size_t batched_ = 0;
  netsim::ImpairmentSpec impairment_;
  boost::asio::steady_timer release_timer_;
  std::chrono::steady_clock::time_point started_{};
  std::array<std::byte, proto::kMaxDatagramBytes> impaired_{};  // one datagram, token in place, on its way in or out
};

}  // namespace posecast::server
