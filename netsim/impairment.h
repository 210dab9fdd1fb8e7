#pragma once
// An in-process network impairment simulator for datagrams (there is no
// netem on the machines this runs on): loss, delay, jitter, reordering and
// duplication, seeded, with time injected by the caller. A receive path puts
// each datagram in with its arrival time and takes out what is due; tests and
// benchmarks get the same impairments for the same seed.
//
// The model follows netem's: each datagram is lost with probability `loss`;
// else it is delayed by `delay` + a uniform offset in [-jitter, +jitter]
// (never below 0), so jitter alone can reorder; with probability `reorder` it
// skips the delay and is due at once (it overtakes those queued); with
// probability `duplicate` a second copy is queued with its own delay. An
// outage drops everything put in during [outage_start, outage_start +
// outage_duration) on the caller's clock (a link that is down, e.g. a Wi-Fi
// handover); the generator draws for those datagrams as it would without the
// outage, so the rest of a seeded run is the same datagram for datagram.
#include <chrono>
#include <cstddef>
#include <cstdint>
#include <random>
#include <span>
#include <string>
#include <string_view>
#include <vector>

#include <tl/expected.hpp>

namespace posecast::netsim {

using Micros = std::chrono::microseconds;  // on the caller's clock

struct ImpairmentSpec {
  double loss = 0, reorder = 0, duplicate = 0;  // probabilities in [0, 1]
  Micros delay{0}, jitter{0};
  Micros outage_start{0}, outage_duration{0};  // duration 0: no outage
  uint64_t seed = 1;

  bool active() const {
    return loss > 0 || reorder > 0 || duplicate > 0 || delay.count() > 0 || jitter.count() > 0 ||
           outage_duration.count() > 0;
  }
};

inline constexpr Micros kMaxImpairmentDelay = std::chrono::seconds(10);  // delay, jitter, outage duration
inline constexpr Micros kMaxOutageStart = std::chrono::hours(1);

// "loss=5%,delay=80ms,jitter=20ms,reorder=1%,dup=0.5%,outage=3s+1s,seed=7":
// any subset, in any order; percentages take `%` (or a fraction without it),
// times `ms`, `us` or `s`; outage=START+DURATION. An empty text is no
// impairment. The error names the bad item.
tl::expected<ImpairmentSpec, std::string> parse_impairment(std::string_view text);
std::string to_string(const ImpairmentSpec& s);

struct ImpairmentCounters {
  uint64_t offered = 0;     // datagrams put in
  uint64_t lost = 0;        // dropped by `loss`
  uint64_t outage = 0;      // dropped by the outage
  uint64_t duplicated = 0;  // extra copies queued
  uint64_t reordered = 0;   // sent ahead by `reorder`
  uint64_t overflowed = 0;  // dropped because the queue was full
  uint64_t delivered = 0;   // taken out
};

class ImpairedLink {
 public:
  // capacity: datagrams held at once (each up to max_datagram_bytes); both
  // buffers are allocated here, never while running.
  ImpairedLink(const ImpairmentSpec& spec, std::size_t capacity, std::size_t max_datagram_bytes);

  // A datagram that arrived at `now`. Longer than max_datagram_bytes: cut.
  void put(std::span<const std::byte> datagram, Micros now);
  // The earliest datagram due at `now` copied into `out`; returns its size, 0
  // when none is due.
  std::size_t take(Micros now, std::span<std::byte> out);
  // When the next datagram is due, or Micros::max() when none is queued.
  Micros next_due() const;
  std::size_t queued() const { return heap_size_; }
  const ImpairmentCounters& counters() const { return counters_; }

 private:
  struct Entry {
    Micros due;
    uint64_t order;  // ties in queueing order
    uint32_t slot;
    uint32_t size;
  };
  void enqueue(std::span<const std::byte> datagram, Micros due);
  bool chance(double p);

  ImpairmentSpec spec_;
  std::size_t max_bytes_;
  std::mt19937_64 rng_;
  std::vector<std::byte> storage_;  // capacity slots of max_bytes_
  std::vector<uint32_t> free_slots_;
  std::vector<Entry> heap_;         // min-heap on (due, order), heap_size_ entries used
  std::size_t heap_size_ = 0;
  uint64_t next_order_ = 0;
  ImpairmentCounters counters_;
};

}  // namespace posecast::netsim
