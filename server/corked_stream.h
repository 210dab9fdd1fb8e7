#pragma once
// CorkedStream: the layer under a WsSession's WebSocket stream that sends a
// client's whole batch of messages with one socket write, as TCP's gathered
// write does. Beast writes one message per operation (a syscall and two
// handler dispatches each: at 10 subscriptions twice TCP's CPU per client),
// so the session frames its binary data messages itself into the batch
// (RFC 6455 §5.2: a server's frames are unmasked, FIN set, no extensions are
// negotiated) and Beast keeps everything else: the handshake, reading,
// pongs, close frames. Those writes of Beast's pass straight through; one
// that comes while a batch is in flight is queued behind it, and a batch
// waits for one of Beast's in flight, so two writes never overlap on the
// socket and no frame is ever split by another.
#include <cstddef>
#include <cstdint>
#include <functional>
#include <span>
#include <utility>
#include <vector>

#include <boost/asio/bind_allocator.hpp>
#include <boost/asio/buffer.hpp>
#include <boost/asio/post.hpp>
#include <boost/asio/recycling_allocator.hpp>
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

  // Beast's own writes.
  template <class ConstBuffers, class Handler>
  void async_write_some(const ConstBuffers& buffers, Handler&& handler) {
    if (!flushing_) {
      ++beast_writes_;
      return next_.async_write_some(
          buffers, [this, h = std::forward<Handler>(handler)](const boost::system::error_code& ec, std::size_t n) mutable {
            if (--beast_writes_ == 0 && waiting_done_) write_batch(std::exchange(waiting_done_, nullptr));
            h(ec, n);
          });
    }
    const std::size_t n = boost::asio::buffer_size(buffers);
    const std::size_t at = queued_.size();
    queued_.resize(at + n);
    boost::asio::buffer_copy(boost::asio::buffer(queued_.data() + at, n), buffers);
    boost::asio::post(next_.get_executor(),
                      boost::beast::bind_front_handler(std::forward<Handler>(handler), boost::system::error_code{}, n));
  }

  // Appends one binary WebSocket message (a single unmasked final frame) to
  // the batch. Only between flushes.
  void append_binary(std::span<const std::byte> payload) {
    std::byte header[10];
    std::size_t h = 2;
    header[0] = std::byte{0x82};  // FIN, opcode 2 (binary)
    const uint64_t n = payload.size();
    if (n < 126) {
      header[1] = std::byte(n);
    } else if (n <= 0xFFFF) {
      header[1] = std::byte{126};
      header[2] = std::byte(n >> 8), header[3] = std::byte(n);
      h = 4;
    } else {
      header[1] = std::byte{127};
      for (int i = 0; i < 8; ++i) header[2 + i] = std::byte(n >> (56 - 8 * i));
      h = 10;
    }
    batch_.insert(batch_.end(), header, header + h);
    batch_.insert(batch_.end(), payload.begin(), payload.end());
  }

  // Sends the batch with one write (after any of Beast's in flight);
  // done(ec, bytes) once it, and whatever Beast wrote meanwhile, is out.
  template <class Handler>
  void flush(Handler&& done) {
    flushing_ = true;
    if (beast_writes_ > 0) {  // rare: only then is the handler stored (and allocated)
      waiting_done_ = std::forward<Handler>(done);
      return;
    }
    write_batch(std::forward<Handler>(done));
  }
  // Bytes the batch buffers hold at most: charged to the client's budget.
  std::size_t capacity() const { return batch_.capacity() + queued_.capacity(); }

 private:
  template <class Handler>
  void write_batch(Handler&& done) {
    // Asio's recycling allocator: the write's state reuses the last one's memory.
    boost::asio::async_write(
        next_, boost::asio::buffer(batch_),
        boost::asio::bind_allocator(boost::asio::recycling_allocator<void>(),
                                    [this, done = std::forward<Handler>(done)](const boost::system::error_code& ec,
                                                                               std::size_t n) mutable {
                                      batch_.clear();
                                      flushed_ += n;
                                      if (!ec && !queued_.empty()) {
                                        std::swap(batch_, queued_);
                                        return write_batch(std::move(done));
                                      }
                                      flushing_ = false;
                                      done(ec, std::exchange(flushed_, 0));
                                    }));
  }

  next_layer_type next_;
  std::vector<std::byte> batch_, queued_;
  std::function<void(const boost::system::error_code&, std::size_t)> waiting_done_;  // a flush behind Beast's write
  std::size_t flushed_ = 0;
  int beast_writes_ = 0;
  bool flushing_ = false;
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
