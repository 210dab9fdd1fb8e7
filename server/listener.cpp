#include "server/listener.h"

#include <fmt/format.h>

#include "server/log.h"

namespace posecast::server {

namespace asio = boost::asio;

namespace {

// A failing accept (out of descriptors, say) is retried after this pause, not
// in a loop that spins and logs as fast as accept fails.
constexpr std::chrono::milliseconds kAcceptRetry{100};

}  // namespace

Listener::Listener(asio::io_context& io, OnAccept on_accept)
    : acceptor_(io), retry_(io), on_accept_(std::move(on_accept)) {}

tl::expected<uint16_t, std::string> Listener::open(const std::string& host, uint16_t port) {
  // One helper reports every failing step, as Beast's fail(ec, what).
  auto fail = [](const boost::system::error_code& ec, const char* what) {
    return tl::unexpected(fmt::format("{}: {}", what, ec.message()));
  };
  boost::system::error_code ec;
  const auto address = asio::ip::make_address(host, ec);
  if (ec) return fail(ec, "bind address");
  const asio::ip::tcp::endpoint ep(address, port);
  acceptor_.open(ep.protocol(), ec);
  if (ec) return fail(ec, "open");
  acceptor_.set_option(asio::socket_base::reuse_address(true), ec);
  if (ec) return fail(ec, "set_option");
  acceptor_.bind(ep, ec);
  if (ec) return fail(ec, "bind");
  acceptor_.listen(asio::socket_base::max_listen_connections, ec);
  if (ec) return fail(ec, "listen");
  return acceptor_.local_endpoint().port();
}

void Listener::start() { accept(); }

void Listener::close() {
  boost::system::error_code ignored;
  acceptor_.close(ignored);
  retry_.cancel();
}

void Listener::accept() {
  acceptor_.async_accept([this](const boost::system::error_code& ec, asio::ip::tcp::socket socket) {
    if (ec == asio::error::operation_aborted || !acceptor_.is_open()) return;
    if (ec) {
      // Out of descriptors and the like: report, and retry after a pause
      // rather than spinning (and logging) as fast as accept fails.
      log_event(LogLevel::kError, "accept_failed", {{"error", ec.message()}, {"retry_ms", kAcceptRetry.count()}});
      retry_.expires_after(kAcceptRetry);
      retry_.async_wait([this](const boost::system::error_code& e) {
        if (!e) accept();
      });
      return;
    }
    on_accept_(std::move(socket));
    accept();
  });
}

}  // namespace posecast::server
