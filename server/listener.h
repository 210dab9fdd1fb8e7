#pragma once
// Listener: accepts connections and hands each to a new Session; refuses
// clients beyond max_clients with `server_full`, and beyond max_per_address
// from one source address with `address_limit`.
#include <functional>
#include <memory>
#include <string>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <tl/expected.hpp>

#include "server/session.h"

namespace posecast::server {

class ControlHandler;
class SessionRegistry;

class Listener {
 public:
  Listener(boost::asio::io_context& io, SessionRegistry& registry, ControlHandler& control, const SessionConfig& config,
           std::size_t max_clients, std::size_t max_per_address);
  // Opens, binds and listens; returns the bound port (the real one for port 0).
  tl::expected<uint16_t, std::string> open(const std::string& host, uint16_t port);
  void start();
  void close();

 private:
  void accept();

  boost::asio::ip::tcp::acceptor acceptor_;
  boost::asio::steady_timer retry_;  // after an accept error (e.g. out of descriptors)
  SessionRegistry& registry_;
  ControlHandler& control_;
  const SessionConfig& config_;
  std::size_t max_clients_;
  std::size_t max_per_address_;  // 0: no cap
};

}  // namespace posecast::server
