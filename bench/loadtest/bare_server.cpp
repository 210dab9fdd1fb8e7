#include "bench/loadtest/bare_server.h"

#include <arpa/inet.h>
#include <netinet/in.h>
#include <netinet/tcp.h>
#include <signal.h>
#include <sys/epoll.h>
#include <sys/signalfd.h>
#include <sys/socket.h>
#include <sys/timerfd.h>
#include <sys/uio.h>
#include <unistd.h>

#include <algorithm>
#include <array>
#include <cerrno>
#include <charconv>
#include <cstdio>
#include <cstring>
#include <memory>
#include <stdexcept>
#include <string>
#include <vector>

#include "bench/loadtest/cpu_usage.h"
#include "proto/control.h"
#include "proto/framing.h"
#include "proto/handshake.h"
#include "server/avatar_sim.h"
#include "server/scene.h"

namespace posecast::loadtest {

namespace {

constexpr int kWindowOpen = SIGUSR1, kWindowClose = SIGUSR2;
constexpr std::size_t kMaxRequestBytes = 64 * 1024;  // a client's unparsed input

void put_le(std::byte* at, uint64_t v, int bytes) {
  for (int i = 0; i < bytes; ++i) at[i] = std::byte(v >> (8 * i) & 0xff);
}

struct Client {
  int fd = -1;
  std::vector<std::byte> input;
  std::vector<uint32_t> avatars;  // subscribed
  std::vector<std::byte> pending;  // the unsent end of the last writev
};

struct Counters {
  uint64_t ticks = 0, missed_ticks = 0, writes = 0, frames = 0, bytes = 0, dropped_frames = 0, errors = 0;
};

class BareServer {
 public:
  explicit BareServer(const BareServerOptions& o) : o_(o) {
    // The frames: each avatar's first TRS_Q frame, as the server encodes it.
    auto loaded = server::load_scene(server::demo_scene(o.avatars));
    if (!loaded) throw std::runtime_error("cannot load the demo scene");
    server::TickScratch scratch;
    for (std::size_t i = 0; i < loaded->size(); ++i) {
      server::AvatarSim sim(uint32_t(i), (*loaded)[i]);
      server::PoseStream& s = sim.enable_stream(server::StreamKind::kTrsQ);
      s.subscribers = 1;
      sim.run_tick(1, 1.0 / o.hz, 1.0 / o.hz, scratch);
      const server::PoseStream::Slot* slot = s.take_latest();
      if (slot == nullptr) throw std::runtime_error("no frame encoded");
      frames_.emplace_back(slot->bytes.get(), slot->bytes.get() + slot->size);
    }
    listen_fd_ = ::socket(AF_INET, SOCK_STREAM | SOCK_NONBLOCK, 0);
    sockaddr_in a{};
    a.sin_family = AF_INET;
    a.sin_addr.s_addr = htonl(INADDR_LOOPBACK);
    socklen_t len = sizeof a;
    if (listen_fd_ < 0 || ::bind(listen_fd_, reinterpret_cast<sockaddr*>(&a), sizeof a) != 0 ||
        ::listen(listen_fd_, SOMAXCONN) != 0 || ::getsockname(listen_fd_, reinterpret_cast<sockaddr*>(&a), &len) != 0)
      throw std::runtime_error(std::string("listen: ") + std::strerror(errno));
    port_ = ntohs(a.sin_port);
    epoll_ = ::epoll_create1(0);
    timer_ = ::timerfd_create(CLOCK_MONOTONIC, TFD_NONBLOCK);
    sigset_t set;
    sigemptyset(&set);
    for (int s : {kWindowOpen, kWindowClose, SIGTERM}) sigaddset(&set, s);
    sigprocmask(SIG_BLOCK, &set, nullptr);
    signals_ = ::signalfd(-1, &set, SFD_NONBLOCK);
    if (epoll_ < 0 || timer_ < 0 || signals_ < 0) throw std::runtime_error("epoll, timerfd or signalfd");
    for (int fd : {listen_fd_, timer_, signals_}) watch(fd, EPOLLIN, EPOLL_CTL_ADD);
  }

  uint16_t port() const { return port_; }

  nlohmann::json run() {
    itimerspec t{};
    timespec now{};
    clock_gettime(CLOCK_MONOTONIC, &now);
    const long period_ns = long(1e9 / o_.hz);
    t.it_interval = {0, period_ns};
    t.it_value = now;
    t.it_value.tv_nsec += period_ns;
    if (t.it_value.tv_nsec >= 1000000000L) t.it_value.tv_sec += 1, t.it_value.tv_nsec -= 1000000000L;
    // Absolute: the deadlines stay on the period grid whatever a tick costs.
    timerfd_settime(timer_, TFD_TIMER_ABSTIME, &t, nullptr);
    std::array<epoll_event, 256> events;
    while (running_) {
      const int n = ::epoll_wait(epoll_, events.data(), int(events.size()), -1);
      for (int i = 0; i < n; ++i) {
        const int fd = events[std::size_t(i)].data.fd;
        if (fd == listen_fd_) accept_all();
        else if (fd == timer_) tick();
        else if (fd == signals_) on_signal();
        else on_client(fd, events[std::size_t(i)].events);
      }
    }
    std::size_t connected = 0;
    for (const auto& c : clients_) connected += c != nullptr;
    const Counters& w = window_;
    return {{"cpu_s", window_cpu_.seconds}, {"cpu_system_s", window_cpu_.system}, {"ticks", w.ticks},
            {"missed_ticks", w.missed_ticks}, {"writes", w.writes}, {"frames", w.frames}, {"bytes", w.bytes},
            {"dropped_frames", w.dropped_frames}, {"clients", connected}, {"errors", w.errors}};
  }

 private:
  void watch(int fd, uint32_t events, int op) {
    epoll_event e{};
    e.events = events;
    e.data.fd = fd;
    ::epoll_ctl(epoll_, op, fd, &e);
  }

  Counters& counters() { return measuring_ ? window_ : ignored_; }

  void accept_all() {
    for (;;) {
      const int fd = ::accept4(listen_fd_, nullptr, nullptr, SOCK_NONBLOCK);
      if (fd < 0) return;
      const int one = 1;
      ::setsockopt(fd, IPPROTO_TCP, TCP_NODELAY, &one, sizeof one);  // as the server's sessions
      if (std::size_t(fd) >= clients_.size()) clients_.resize(std::size_t(fd) + 1);
      clients_[std::size_t(fd)] = std::make_unique<Client>();
      clients_[std::size_t(fd)]->fd = fd;
      watch(fd, EPOLLIN, EPOLL_CTL_ADD);
    }
  }

  void close_client(Client& c) {
    ::close(c.fd);  // also leaves the epoll set
    clients_[std::size_t(c.fd)].reset();
  }

  void on_client(int fd, uint32_t events) {
    Client* c = std::size_t(fd) < clients_.size() ? clients_[std::size_t(fd)].get() : nullptr;
    if (c == nullptr) return;
    if (events & EPOLLOUT) {
      const ssize_t n = ::write(fd, c->pending.data(), c->pending.size());
      if (n < 0 && errno != EAGAIN) return close_client(*c);
      if (n > 0) c->pending.erase(c->pending.begin(), c->pending.begin() + n);
      if (c->pending.empty()) watch(fd, EPOLLIN, EPOLL_CTL_MOD);
    }
    if (!(events & (EPOLLIN | EPOLLHUP | EPOLLERR))) return;
    std::byte buffer[4096];
    const ssize_t n = ::read(fd, buffer, sizeof buffer);
    if (n == 0 || (n < 0 && errno != EAGAIN)) return close_client(*c);
    if (n < 0) return;
    c->input.insert(c->input.end(), buffer, buffer + n);
    if (c->input.size() > kMaxRequestBytes) return close_client(*c);
    for (;;) {
      auto h = proto::read_header(c->input);
      if (!h || c->input.size() < proto::kHeaderBytes + h->body_length) break;
      const std::span<const std::byte> body(c->input.data() + proto::kHeaderBytes, h->body_length);
      if (h->type == proto::MessageType::kHello) {
        std::array<std::byte, 256> out;
        const auto size = proto::encode(proto::Welcome{.tick_hz = uint16_t(o_.hz), .server_name = "bare"}, out);
        if (size) (void)::write(fd, out.data(), *size);  // the first bytes on an empty socket: they fit
      } else if (h->type == proto::MessageType::kControl) {
        subscribe(*c, proto::control_text(body));
      }
      c->input.erase(c->input.begin(), c->input.begin() + std::ptrdiff_t(proto::kHeaderBytes + h->body_length));
    }
  }

  void subscribe(Client& c, std::string_view text) {
    auto req = proto::parse_request(text);
    if (!req || req->type != proto::RequestType::kSubscribe) return void(++counters().errors);
    c.avatars.clear();
    if (req->avatars.all)
      for (uint32_t a = 0; a < frames_.size(); ++a) c.avatars.push_back(a);
    for (const std::string& name : req->avatars.names) {
      uint32_t id = 0;
      const auto [p, ec] = std::from_chars(name.data(), name.data() + name.size(), id);
      if (ec == std::errc() && p == name.data() + name.size() && id < frames_.size()) c.avatars.push_back(id);
      else ++counters().errors;
    }
  }

  void tick() {
    uint64_t expirations = 0;
    if (::read(timer_, &expirations, sizeof expirations) != sizeof expirations || expirations == 0) return;
    tick_ += expirations;
    Counters& k = counters();
    ++k.ticks;
    k.missed_ticks += expirations - 1;
    ++sequence_;  // one frame per tick run, as posecast's at update rate 1; a missed tick is no gap
    for (std::vector<std::byte>& f : frames_) {
      put_le(f.data() + proto::kHeaderBytes + 4, sequence_, 4);
      put_le(f.data() + proto::kHeaderBytes + 8, tick_, 8);
    }
    for (auto& cp : clients_) {
      if (!cp || cp->avatars.empty()) continue;
      Client& c = *cp;
      if (!c.pending.empty()) {
        k.dropped_frames += c.avatars.size();
        continue;
      }
      iov_.clear();
      for (uint32_t a : c.avatars) iov_.push_back({frames_[a].data(), frames_[a].size()});
      // One gathered write (IOV_MAX entries at most: more are left for the next tick as dropped).
      const std::size_t count = std::min<std::size_t>(iov_.size(), IOV_MAX);
      const ssize_t n = ::writev(c.fd, iov_.data(), int(count));
      if (n < 0) {
        if (errno == EAGAIN) k.dropped_frames += c.avatars.size();
        else close_client(c);
        continue;
      }
      ++k.writes;
      k.bytes += uint64_t(n);
      // Frames written whole; the rest of a partial write waits for EPOLLOUT.
      std::size_t sent = std::size_t(n);
      for (std::size_t i = 0; i < count; ++i) {
        const std::size_t len = iov_[i].iov_len;
        if (sent >= len) {
          sent -= len, ++k.frames;
          continue;
        }
        const auto* base = static_cast<const std::byte*>(iov_[i].iov_base);
        c.pending.insert(c.pending.end(), base + sent, base + len);
        sent = 0;
        ++k.frames;  // it completes from pending, before any later frame
      }
      k.dropped_frames += c.avatars.size() - count;
      if (!c.pending.empty()) watch(c.fd, EPOLLIN | EPOLLOUT, EPOLL_CTL_MOD);
    }
  }

  void on_signal() {
    signalfd_siginfo info{};
    while (::read(signals_, &info, sizeof info) == sizeof info) {
      if (int(info.ssi_signo) == kWindowOpen) {
        measuring_ = true;
        window_ = {};
        window_cpu_ = process_cpu();
      } else if (int(info.ssi_signo) == kWindowClose) {
        measuring_ = false;
        window_cpu_ = process_cpu() - window_cpu_;
      } else {
        running_ = false;
      }
    }
  }

  BareServerOptions o_;
  std::vector<std::vector<std::byte>> frames_;  // per avatar: one whole POSE message
  std::vector<std::unique_ptr<Client>> clients_;  // by fd
  std::vector<iovec> iov_;
  int listen_fd_ = -1, epoll_ = -1, timer_ = -1, signals_ = -1;
  uint16_t port_ = 0;
  uint64_t tick_ = 0;
  uint32_t sequence_ = 0;
  bool running_ = true, measuring_ = false;
  Counters window_, ignored_;
  CpuTime window_cpu_;
};

}  // namespace

nlohmann::json run_bare_server(const BareServerOptions& o) {
  // A write to a client that has closed and reset its connection fails with
  // EPIPE, and the client is dropped: without this, the SIGPIPE it raises
  // ended the process, as it would posecast-server's (server/main.cpp).
  ::signal(SIGPIPE, SIG_IGN);
  BareServer s(o);
  std::printf("listening on 127.0.0.1:%u\n", unsigned(s.port()));
  std::fflush(stdout);
  return s.run();
}

}  // namespace posecast::loadtest
