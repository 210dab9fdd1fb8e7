#include "server/http_server.h"

#include <algorithm>
#include <cctype>
#include <charconv>
#include <optional>

#include <boost/beast/core.hpp>
#include <boost/beast/http.hpp>
#include <boost/beast/websocket/rfc6455.hpp>
#include <fmt/format.h>

#include "server/control_handler.h"
#include "server/metrics.h"
#include "server/session_registry.h"
#include "server/ws_session.h"

namespace posecast::server {

namespace asio = boost::asio;
namespace beast = boost::beast;
namespace http = beast::http;

namespace {

bool iequals(std::string_view a, std::string_view b) {
  return a.size() == b.size() && std::equal(a.begin(), a.end(), b.begin(), [](char x, char y) {
           return std::tolower(static_cast<unsigned char>(x)) == std::tolower(static_cast<unsigned char>(y));
         });
}

// Percent-decodes a URL path segment; nullopt for a bad escape or a NUL.
std::optional<std::string> percent_decode(std::string_view s) {
  std::string out;
  out.reserve(s.size());
  auto hex = [](char c) -> int {
    if (c >= '0' && c <= '9') return c - '0';
    if (c >= 'a' && c <= 'f') return c - 'a' + 10;
    if (c >= 'A' && c <= 'F') return c - 'A' + 10;
    return -1;
  };
  for (std::size_t i = 0; i < s.size(); ++i) {
    if (s[i] != '%') {
      out += s[i];
      continue;
    }
    if (i + 2 >= s.size()) return std::nullopt;
    const int hi = hex(s[i + 1]), lo = hex(s[i + 2]);
    if (hi < 0 || lo < 0 || (hi == 0 && lo == 0)) return std::nullopt;
    out += char(hi * 16 + lo);
    i += 2;
  }
  return out;
}

// The value of `key` in a query string ("offset=3&x=y"), if present.
std::optional<std::string_view> query_value(std::string_view query, std::string_view key) {
  while (!query.empty()) {
    const std::size_t amp = query.find('&');
    const std::string_view pair = query.substr(0, amp);
    if (pair.size() > key.size() && pair.starts_with(key) && pair[key.size()] == '=') return pair.substr(key.size() + 1);
    if (amp == std::string_view::npos) break;
    query.remove_prefix(amp + 1);
  }
  return std::nullopt;
}

bool origin_allowed(const HttpRequest& req, const HttpConfig& config) {
  const auto origin = req.find(http::field::origin);
  if (origin == req.end()) return true;  // not a browser: Origin protects browsers' users only
  const std::string_view o = origin->value();
  if (config.allowed_origins.empty()) {
    const std::string_view host = req[http::field::host];
    return !host.empty() && (iequals(o, fmt::format("http://{}", host)) || iequals(o, fmt::format("https://{}", host)));
  }
  return std::any_of(config.allowed_origins.begin(), config.allowed_origins.end(),
                     [&](const std::string& a) { return a == "*" || iequals(a, o); });
}

}  // namespace

// One plain HTTP connection: reads a request, answers it, and reads the
// next while the client keeps the connection alive; hands itself over to a
// WsSession on an upgrade of /stream.
class HttpSession : public std::enable_shared_from_this<HttpSession> {
 public:
  HttpSession(asio::ip::tcp::socket socket, HttpServer& server) : stream_(std::move(socket)), server_(server) {}

  void read() {
    parser_.emplace();
    parser_->header_limit(kMaxHttpHeaderBytes);
    stream_.expires_after(server_.http_.request_timeout);
    http::async_read(stream_, buffer_, *parser_, [self = shared_from_this()](const beast::error_code& ec, std::size_t) {
      self->on_read(ec);
    });
  }

  void close() {
    beast::error_code ignored;
    stream_.socket().shutdown(asio::ip::tcp::socket::shutdown_both, ignored);
    stream_.close();
  }

 private:
  void on_read(const beast::error_code& ec) {
    if (ec == http::error::end_of_stream || ec == beast::error::timeout || ec == asio::error::operation_aborted)
      return close();
    if (ec == http::error::header_limit)
      return fail(http::status::request_header_fields_too_large,
                  fmt::format("request header over {} bytes", kMaxHttpHeaderBytes));
    if (ec == http::error::unexpected_body || ec == http::error::body_limit)
      return fail(http::status::payload_too_large, "requests carry no body");
    if (ec) return fail(http::status::bad_request, ec.message());
    const HttpRequest& req = parser_->get();
    if (req.method() != http::verb::get && req.method() != http::verb::head)
      return respond_text(http::status::method_not_allowed, "only GET and HEAD\n", "text/plain", true);
    const std::string_view target = req.target();
    if (!target.starts_with('/')) return fail(http::status::bad_request, "the target must be a path");
    const std::size_t q = target.find('?');
    const std::string_view path = target.substr(0, q);
    const std::string_view query = q == std::string_view::npos ? std::string_view() : target.substr(q + 1);
    if (path == "/stream") return upgrade(req);
    if (path == "/avatars") return avatars(query);
    if (path.starts_with("/avatars/")) return avatar_file(path.substr(9));
    if (path == "/metrics") return metrics();
    if (const StaticFile* f = server_.content_.files.find(path)) return static_file(*f);
    respond_text(http::status::not_found, "not found\n", "text/plain");
  }

  void upgrade(const HttpRequest& req) {
    if (!beast::websocket::is_upgrade(req))
      return respond_text(http::status::upgrade_required, "/stream is a WebSocket endpoint\n", "text/plain");
    if (!origin_allowed(req, server_.http_))
      return fail(http::status::forbidden, fmt::format("origin {} is not allowed (--allow-origin)",
                                                      std::string_view(req[http::field::origin])));
    stream_.expires_never();
    auto& content = server_.content_;
    auto ws = std::make_shared<WsSession>(std::move(stream_), content.registry, content.control, server_.session_);
    ws->accept(req);  // builds its response from req now: req may go with this session
  }

  void avatars(std::string_view query) {
    std::size_t offset = 0;
    if (const auto v = query_value(query, "offset")) {
      const auto [end, err] = std::from_chars(v->data(), v->data() + v->size(), offset);
      if (err != std::errc() || end != v->data() + v->size())
        return fail(http::status::bad_request, "offset must be a whole number");
    }
    respond_text(http::status::ok, server_.content_.control.list_json(std::nullopt, offset).dump(), "application/json");
  }

  void avatar_file(std::string_view file) {
    if (!file.ends_with(".glb")) return respond_text(http::status::not_found, "not found\n", "text/plain");
    const auto name = percent_decode(file.substr(0, file.size() - 4));
    if (!name) return fail(http::status::bad_request, "bad percent-escape in the avatar name");
    const Glb glb = server_.content_.avatars.glb(*name);
    if (!glb) return respond_text(http::status::not_found, "no avatar of that name\n", "text/plain");
    http::response<http::vector_body<uint8_t>> res{http::status::ok, parser_->get().version()};
    res.set(http::field::content_type, "model/gltf-binary");
    res.body() = *glb;  // a copy the response owns; avatars' files are small beside a frame stream
    send(std::move(res));
  }

  void metrics() {
    const HttpContent& c = server_.content_;
    MetricsInputs in{c.registry.stats(), c.registry.memory_budget()};
    for (std::size_t t = 0; t < kTransports; ++t) in.clients_by_transport[t] = c.registry.clients(Transport(t));
    in.avatars = c.control.live_avatar_count();
    in.tick_hz = c.tick_hz;
    in.tick_threads = c.tick_threads;
    in.io_threads = c.registry.io_threads();
    in.resident_bytes = resident_bytes();
    respond_text(http::status::ok, prometheus_text(in), "text/plain; version=0.0.4; charset=utf-8");
  }

  void static_file(const StaticFile& f) {
    http::file_body::value_type body;
    beast::error_code ec;
    body.open(f.path.c_str(), beast::file_mode::scan, ec);
    if (ec) return respond_text(http::status::not_found, "not found\n", "text/plain");
    http::response<http::file_body> res{std::piecewise_construct, std::make_tuple(std::move(body)),
                                        std::make_tuple(http::status::ok, parser_->get().version())};
    res.set(http::field::content_type, f.content_type);
    // The viewer's files change with the server: never serve a stale module.
    res.set(http::field::cache_control, "no-cache");
    send(std::move(res));
  }

  // A refusal: the reason as text, then the connection closes.
  void fail(http::status status, std::string_view why) {
    respond_text(status, fmt::format("{}\n", why), "text/plain", true);
  }

  void respond_text(http::status status, std::string body, std::string_view type, bool close = false) {
    http::response<http::string_body> res{status, parser_ && parser_->is_header_done() ? parser_->get().version() : 11};
    res.set(http::field::content_type, type);
    if (status == http::status::method_not_allowed) res.set(http::field::allow, "GET, HEAD");
    res.body() = std::move(body);
    if (close) res.keep_alive(false);
    send(std::move(res));
  }

  template <class Body>
  void send(http::response<Body>&& res) {
    res.set(http::field::server, "posecast");
    const bool request_ok = parser_ && parser_->is_header_done();
    if (!request_ok || !parser_->get().keep_alive()) res.keep_alive(false);
    res.prepare_payload();
    if (request_ok && parser_->get().method() == http::verb::head)  // the same header, no body
      return write(http::response<http::empty_body>(std::move(res.base())));
    write(std::move(res));
  }

  template <class Body>
  void write(http::response<Body>&& res) {
    auto sp = std::make_shared<http::response<Body>>(std::move(res));
    stream_.expires_after(server_.http_.request_timeout);
    http::async_write(stream_, *sp, [self = shared_from_this(), sp](const beast::error_code& ec, std::size_t) {
      if (ec || !sp->keep_alive()) return self->close();
      self->read();
    });
  }

  beast::tcp_stream stream_;
  HttpServer& server_;
  beast::flat_buffer buffer_;
  std::optional<http::request_parser<http::empty_body>> parser_;
};

void HttpServer::serve(asio::ip::tcp::socket socket) {
  std::erase_if(live_, [](const std::weak_ptr<HttpSession>& w) { return w.expired(); });
  if (closed_ || live_.size() >= http_.max_connections) {
    boost::system::error_code ignored;
    socket.close(ignored);  // too many open: the client retries later
    return;
  }
  auto s = std::make_shared<HttpSession>(std::move(socket), *this);
  live_.push_back(s);
  s->read();
}

void HttpServer::close_all() {
  closed_ = true;
  for (auto& w : live_)
    if (auto s = w.lock()) s->close();
  live_.clear();
}

}  // namespace posecast::server
