#pragma once
// A blocking HTTP/1.1 exchange with an in-process server on 127.0.0.1, for
// the tests of its HTTP endpoints: one request, the whole response read until
// the server closes (Connection: close). Every read gives up after
// kHttpReadTimeout: a failing test fails, it never hangs.
#include <sys/socket.h>

#include <chrono>
#include <string>

#include <boost/asio/ip/tcp.hpp>
#include <boost/asio/read.hpp>
#include <boost/asio/write.hpp>
#include <fmt/format.h>

namespace posecast::test {

inline constexpr std::chrono::milliseconds kHttpReadTimeout{5000};

inline void set_receive_timeout(boost::asio::ip::tcp::socket& s, std::chrono::milliseconds t) {
  timeval tv{long(t.count() / 1000), long(t.count() % 1000) * 1000};
  ::setsockopt(s.native_handle(), SOL_SOCKET, SO_RCVTIMEO, &tv, sizeof tv);
}

inline std::string http_exchange(uint16_t port, const std::string& request) {
  namespace asio = boost::asio;
  asio::io_context io;
  asio::ip::tcp::socket s(io);
  s.connect({asio::ip::make_address("127.0.0.1"), port});
  set_receive_timeout(s, kHttpReadTimeout);
  asio::write(s, asio::buffer(request));
  std::string out;
  boost::system::error_code ec;
  asio::read(s, asio::dynamic_buffer(out), ec);
  return out;
}

inline std::string http_get(uint16_t port, const std::string& target, const std::string& extra_headers = "") {
  return http_exchange(port, fmt::format("GET {} HTTP/1.1\r\nHost: 127.0.0.1\r\n{}Connection: close\r\n\r\n", target,
                                         extra_headers));
}

inline std::string status_line(const std::string& response) { return response.substr(0, response.find("\r\n")); }

inline std::string body_of(const std::string& response) {
  const auto p = response.find("\r\n\r\n");
  return p == std::string::npos ? "" : response.substr(p + 4);
}

}  // namespace posecast::test
