#pragma once
// CorkedStream: the layer under a WsSession's WebSocket stream that makes a
// batch of WebSocket messages one socket write, as TCP's gathered write
// does. Beast writes one message per call; while corked, each write is
// copied into the batch and completes at once, and flush() sends the batch
// with one write. Writes Beast makes on its own (the handshake's response,
// pongs, close frames) pass straight through, or, while a flush is in
// flight, follow it, so two writes never overlap on the socket.
#include <cstddef>
#include <utility>
#include <vector>

#include <boost/asio/buffer.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/write.hpp>
#include <boost/beast/core/bind_handler.hpp>
#include <boost/beast/core/tcp_stream.hpp>
#include <boost/beast/websocket/teardown.hpp>

namespace posecast::server {

class CorkedStream {
 public:
  using next_layer_type = boost::beast::tcp_stream;
  using executor_type = next_layer_type::executor_type;

  explicit CorkedStream(next_layer_type&& next) : next_(std::move(next)) {}

  executor_type get_executor() noexcept { return next_.get_executor(); }
  next_layer_type& next_layer() noexcept { return next_; }
  const next_layer_type& next_layer() const noexcept { return next_; }

  template <class MutableBuffers, class Handler>
  void async_read_some(const MutableBuffers& buffers, Handler&& handler) {
    next_.async_read_some(buffers, std::forward<Handler>(handler));
  }

  template <class ConstBuffers, class Handler>
  void async_write_some(const ConstBuffers& buffers, Handler&& handler) {
    if (!corked_ && !flushing_) return next_.async_write_some(buffers, std::forward<Handler>(handler));
    std::vector<std::byte>& into = flushing_ ? after_flush_ : batch_;
    const std::size_t n = boost::asio::buffer_size(buffers);
    const std::size_t at = into.size();
    into.resize(at + n);
    boost::asio::buffer_copy(boost::asio::buffer(into.data() + at, n), buffers);
    boost::asio::post(next_.get_executor(),
                      boost::beast::bind_front_handler(std::forward<Handler>(handler), boost::system::error_code{}, n));
  }

  void cork() { corked_ = true; }
  // Sends what was written since cork() with one write; done(ec, bytes)
  // once it, and whatever Beast wrote meanwhile, is out.
  template <class Handler>
  void flush(Handler&& done) {
    corked_ = false;
    flushing_ = true;
    boost::asio::async_write(next_, boost::asio::buffer(batch_),
                             [this, done = std::forward<Handler>(done)](const boost::system::error_code& ec,
                                                                        std::size_t n) mutable {
                               batch_.clear();
                               flushed_ += n;
                               if (!ec && !after_flush_.empty()) {
                                 std::swap(batch_, after_flush_);
                                 return flush(std::move(done));
                               }
                               flushing_ = false;
                               done(ec, std::exchange(flushed_, 0));
                             });
  }
  // Bytes the batch buffers hold at most: charged to the client's budget.
  std::size_t capacity() const { return batch_.capacity() + after_flush_.capacity(); }

 private:
  next_layer_type next_;
  std::vector<std::byte> batch_, after_flush_;
  std::size_t flushed_ = 0;
  bool corked_ = false, flushing_ = false;
};

// Beast's customisation points for closing a WebSocket over this layer.
inline void teardown(boost::beast::role_type role, CorkedStream& s, boost::system::error_code& ec) {
  using boost::beast::websocket::teardown;
  teardown(role, s.next_layer().socket(), ec);
}

template <class TeardownHandler>
void async_teardown(boost::beast::role_type role, CorkedStream& s, TeardownHandler&& handler) {
  using boost::beast::websocket::async_teardown;
  async_teardown(role, s.next_layer().socket(), std::forward<TeardownHandler>(handler));
}

inline void beast_close_socket(CorkedStream& s) {
  boost::system::error_code ignored;
  s.next_layer().socket().close(ignored);
}

}  // namespace posecast::server
