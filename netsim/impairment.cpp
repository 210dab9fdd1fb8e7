#include "netsim/impairment.h"

#include <algorithm>
#include <charconv>
#include <cstdio>
#include <cstring>

namespace posecast::netsim {

namespace {

bool parse_number(std::string_view s, double& out) {
  if (s.empty()) return false;
  const auto r = std::from_chars(s.data(), s.data() + s.size(), out);
  return r.ec == std::errc() && r.ptr == s.data() + s.size() && out >= 0;
}

bool parse_probability(std::string_view s, double& out) {
  const bool percent = !s.empty() && s.back() == '%';
  if (percent) s.remove_suffix(1);
  if (!parse_number(s, out)) return false;
  if (percent) out /= 100;
  return out <= 1;
}

bool parse_duration(std::string_view s, Micros& out, Micros limit = kMaxImpairmentDelay) {
  double scale = 0;
  if (s.ends_with("ms")) scale = 1e3, s.remove_suffix(2);
  else if (s.ends_with("us")) scale = 1, s.remove_suffix(2);
  else if (s.ends_with("s")) scale = 1e6, s.remove_suffix(1);
  double v;
  if (scale == 0 || !parse_number(s, v) || v * scale > double(limit.count())) return false;
  out = Micros(int64_t(v * scale + 0.5));
  return true;
}

bool less_due(const auto& a, const auto& b) { return a.due != b.due ? a.due < b.due : a.order < b.order; }

}  // namespace

tl::expected<ImpairmentSpec, std::string> parse_impairment(std::string_view text) {
  ImpairmentSpec spec;
  bool more = !text.empty();
  while (more) {
    const std::size_t comma = text.find(',');
    const std::string_view item = text.substr(0, comma);
    more = comma != std::string_view::npos;  // "a," has an empty last item: an error
    text = more ? text.substr(comma + 1) : std::string_view{};
    const std::size_t eq = item.find('=');
    const std::string_view key = item.substr(0, eq), value = eq == std::string_view::npos ? "" : item.substr(eq + 1);
    bool ok = false;
    if (key == "loss") ok = parse_probability(value, spec.loss);
    else if (key == "reorder") ok = parse_probability(value, spec.reorder);
    else if (key == "dup") ok = parse_probability(value, spec.duplicate);
    else if (key == "delay") ok = parse_duration(value, spec.delay);
    else if (key == "jitter") ok = parse_duration(value, spec.jitter);
    else if (key == "outage") {
      const std::size_t plus = value.find('+');
      ok = plus != std::string_view::npos && parse_duration(value.substr(0, plus), spec.outage_start, kMaxOutageStart) &&
           parse_duration(value.substr(plus + 1), spec.outage_duration) && spec.outage_duration.count() > 0;
    } else if (key == "seed") {
      const auto r = std::from_chars(value.data(), value.data() + value.size(), spec.seed);
      ok = !value.empty() && r.ec == std::errc() && r.ptr == value.data() + value.size();
    }
    if (!ok) return tl::unexpected("bad impairment '" + std::string(item) +
                                   "' (want loss=P%, delay=Tms, jitter=Tms, reorder=P%, dup=P%, outage=Ts+Ts, seed=N)");
  }
  return spec;
}

std::string to_string(const ImpairmentSpec& s) {
  char buf[200], outage[64] = "";
  if (s.outage_duration.count() > 0)
    std::snprintf(outage, sizeof outage, ",outage=%gms+%gms", double(s.outage_start.count()) / 1000,
                  double(s.outage_duration.count()) / 1000);
  std::snprintf(buf, sizeof buf, "loss=%g%%,delay=%gms,jitter=%gms,reorder=%g%%,dup=%g%%%s,seed=%llu", s.loss * 100,
                double(s.delay.count()) / 1000, double(s.jitter.count()) / 1000, s.reorder * 100, s.duplicate * 100,
                outage, static_cast<unsigned long long>(s.seed));
  return buf;
}

ImpairedLink::ImpairedLink(const ImpairmentSpec& spec, std::size_t capacity, std::size_t max_datagram_bytes)
    : spec_(spec), max_bytes_(max_datagram_bytes), rng_(spec.seed), storage_(capacity * max_datagram_bytes),
      heap_(capacity) {
  free_slots_.reserve(capacity);
  for (std::size_t i = capacity; i-- > 0;) free_slots_.push_back(uint32_t(i));
}

bool ImpairedLink::chance(double p) { return p > 0 && std::uniform_real_distribution<double>(0, 1)(rng_) < p; }

void ImpairedLink::put(std::span<const std::byte> datagram, Micros now) {
  ++counters_.offered;
  // Inside an outage the draws are made all the same, so that an outage
  // changes nothing else in a seeded run.
  const bool down = now >= spec_.outage_start && now - spec_.outage_start < spec_.outage_duration;
  if (chance(spec_.loss)) {
    ++(down ? counters_.outage : counters_.lost);
    return;
  }
  const int copies = chance(spec_.duplicate) ? 2 : 1;
  Micros due[2];
  bool reordered[2];
  for (int c = 0; c < copies; ++c) {
    due[c] = now;
    reordered[c] = chance(spec_.reorder);
    if (!reordered[c]) {
      const int64_t j = spec_.jitter.count();
      const int64_t offset = j > 0 ? std::uniform_int_distribution<int64_t>(-j, j)(rng_) : 0;
      due[c] = now + std::max(Micros(0), spec_.delay + Micros(offset));
    }
  }
  if (down) {
    ++counters_.outage;
    return;
  }
  counters_.duplicated += copies - 1;
  for (int c = 0; c < copies; ++c) {
    counters_.reordered += reordered[c];
    enqueue(datagram, due[c]);
  }
}

void ImpairedLink::enqueue(std::span<const std::byte> datagram, Micros due) {
  if (free_slots_.empty()) {
    ++counters_.overflowed;
    return;
  }
  const uint32_t slot = free_slots_.back();
  free_slots_.pop_back();
  const std::size_t size = std::min(datagram.size(), max_bytes_);
  std::memcpy(storage_.data() + slot * max_bytes_, datagram.data(), size);
  heap_[heap_size_++] = {due, next_order_++, slot, uint32_t(size)};
  std::push_heap(heap_.begin(), heap_.begin() + std::ptrdiff_t(heap_size_), [](const Entry& a, const Entry& b) { return less_due(b, a); });
}

std::size_t ImpairedLink::take(Micros now, std::span<std::byte> out) {
  if (heap_size_ == 0 || heap_[0].due > now) return 0;
  std::pop_heap(heap_.begin(), heap_.begin() + std::ptrdiff_t(heap_size_), [](const Entry& a, const Entry& b) { return less_due(b, a); });
  const Entry e = heap_[--heap_size_];
  free_slots_.push_back(e.slot);
  const std::size_t n = std::min<std::size_t>(e.size, out.size());
  std::memcpy(out.data(), storage_.data() + e.slot * max_bytes_, n);
  ++counters_.delivered;
  return n;
}

Micros ImpairedLink::next_due() const { return heap_size_ ? heap_[0].due : Micros::max(); }

}  // namespace posecast::netsim
