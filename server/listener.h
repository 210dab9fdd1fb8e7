#pragma once
// Listener: one accept loop, whatever is served on the port: it hands each
// accepted socket to `on_accept` (the TCP port makes a TcpSession for the
// registry to admit, the HTTP port an HttpSession). After an accept error
// (out of descriptors) it reports and retries after a pause.
#include <functional>
#include <string>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/steady_timer.hpp>
#include <tl/expected.hpp>

namespace posecast::server {

class Listener {
 public:
  using OnAccept = std::function<void(boost::asio::ip::tcp::socket)>;
  Listener(boost::asio::io_context& io, OnAccept on_accept);
  // Opens, binds and listens; returns the bound port (the real one for port 0).
  tl::expected<uint16_t, std::string> open(const std::string& host, uint16_t port);
  void start();
  void close();

 private:
  void accept();

  boost::asio::ip::tcp::acceptor acceptor_;
  boost::asio::steady_timer retry_;
  OnAccept on_accept_;
};

}  // namespace posecast::server
