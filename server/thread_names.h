#pragma once
// Names the server gives its threads (pthread_setname_np: at most 15
// characters). They show in top -H and /proc/PID/task/*/comm, and the load
// test tells the tick's CPU from the I/O thread's by them.
namespace posecast::server {

// The tick's workers (--tick-threads, TickWorkers) are this name and their
// number: posecast-tick1, posecast-tick2, ...
inline constexpr const char* kTickThreadName = "posecast-tick";
// The fan-out's writer threads (--io-threads, SessionRegistry): posecast-io1, ...
inline constexpr const char* kIoThreadName = "posecast-io";

}  // namespace posecast::server
