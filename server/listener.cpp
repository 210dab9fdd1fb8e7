#include "server/listener.h"

#include <fmt/format.h>

#include "server/log.h"
#include "server/session_registry.h"

namespace posecast::server {

namespace asio = boost::asio;

namespace {

// A failing accept (out of descriptors, say) is retried after this pause, not
// in a loop that spins and logs as fast as accept fails.
constexpr std::chrono::milliseconds kAcceptRetry{100};

}  // namespace

Listener::Listener(asio::io_context& io, SessionRegistry& registry, ControlHandler& control, const SessionConfig& config,
                   std::size_t max_clients, std::size_t max_per_address)
    : acceptor_(io),
      retry_(io),
      registry_(registry),
      control_(control),
      config_(config),
      max_clients_(max_clients),
      max_per_address_(max_per_address) {}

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
    auto session = std::make_shared<Session>(std::move(socket), registry_, control_, config_);
    if (registry_.size() >= max_clients_) {
      session->reject("server_full", fmt::format("server full ({} clients)", max_clients_));
    } else if (max_per_address_ > 0 && registry_.connections_from(session->address()) >= max_per_address_) {
      session->reject("address_limit", fmt::format("too many connections from {} (limit {})",
                                                   session->address().to_string(), max_per_address_));
    } else {
      registry_.add(session);
      session->start();
    }
    accept();
  });
}

}  // namespace posecast::server
