#pragma once
// The fan-out's bare bound (issue 14 item 2; BENCHMARKS.md "The fan-out
// against a bare epoll + writev server"): one thread, epoll, non-blocking
// sockets and one gathered writev per client per tick; no Asio, no
// simulation, no budgets. It plays the posecast server only as far as the
// load test's fleet needs: a HELLO gets a WELCOME, a subscribe (avatar ids
// or "*") chooses the avatars. The frames are the server's own bytes: each
// avatar's first TRS_Q frame, encoded once at start by AvatarSim, with only
// the sequence and the tick rewritten each tick (absolute deadlines, a
// timerfd). A client whose last write has not drained skips the tick, its
// frames counted as dropped, as posecast replaces an unsent frame.
#include <cstdint>

#include <nlohmann/json.hpp>

namespace posecast::loadtest {

struct BareServerOptions {
  int avatars = 100;
  int hz = 30;
};

// Prints "listening on 127.0.0.1:PORT" on stdout and serves until SIGTERM.
// SIGUSR1 opens the measured window and SIGUSR2 closes it (the load test
// sends them when it would reset and read a server's stats); returns what
// was measured in the window: cpu_s (the process), cpu_system_s (its part
// in the kernel),
// ticks, missed_ticks (deadlines passed while a tick ran), writes (writev
// calls that sent bytes), frames (frames written whole), bytes,
// dropped_frames, clients, errors (a message the fleet would not send).
nlohmann::json run_bare_server(const BareServerOptions& o);

}  // namespace posecast::loadtest
