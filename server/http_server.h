#pragma once
// The HTTP endpoint (Boost.Beast): one port for the browser viewer's files,
// the avatars' list and glTF files, Prometheus metrics, and the WebSocket
// upgrade of /stream, which becomes a WsSession. Requests are GET or HEAD
// with no body and at most kMaxHttpHeaderBytes of header; each must arrive
// within the request timeout; at most `max_connections` plain HTTP
// connections (the server's --max-clients) are open at once, so a burst of
// viewers opening /stream together is not cut; WebSocket clients then count
// as clients, under the registry's limits. Shaped like Beast's advanced_server.
#include <chrono>
#include <list>
#include <memory>
#include <string>
#include <vector>

#include <boost/asio/ip/tcp.hpp>

#include "server/avatar_files.h"
#include "server/session.h"
#include "server/static_files.h"

namespace posecast::server {

class ControlHandler;
class SessionRegistry;
class HttpSession;

inline constexpr std::uint32_t kMaxHttpHeaderBytes = 8 * 1024;

struct HttpConfig {
  // Origins allowed to open /stream from a browser, e.g. "https://example.org";
  // "*" allows any. Empty: the page's own host only (Origin's host equals Host).
  // A request with no Origin (not a browser) is always allowed.
  std::vector<std::string> allowed_origins;
  std::chrono::milliseconds request_timeout{5000};
  std::size_t max_connections = 1024;  // plain HTTP connections open at once
};

// What requests are answered from.
struct HttpContent {
  StaticFiles files;
  AvatarFiles avatars;
  ControlHandler& control;
  SessionRegistry& registry;
  int tick_hz = 0;
  int tick_threads = 1;
};

// Serves the connections the HTTP port's Listener accepts. I/O thread only.
class HttpServer {
 public:
  HttpServer(HttpContent& content, const HttpConfig& http, const SessionConfig& session)
      : content_(content), http_(http), session_(session) {}
  void serve(boost::asio::ip::tcp::socket socket);
  // Closes every plain HTTP connection (upgraded ones are sessions: the
  // registry closes them); later connections are closed at once.
  void close_all();

 private:
  friend class HttpSession;
  HttpContent& content_;
  const HttpConfig& http_;
  const SessionConfig& session_;
  std::list<std::weak_ptr<HttpSession>> live_;
  bool closed_ = false;
};

}  // namespace posecast::server
