#pragma once
// Bit-packed fields (TRS_Q): bit i of the stream is bit (i mod 8) of byte
// (i / 8); each value is written least significant bit first. The stream ends
// on a byte boundary (zero padding).
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>

namespace posecast::proto {

class BitWriter {
 public:
  explicit BitWriter(std::span<std::byte> out) : out_(out) {}

  // Writes the low `bits` (<= 32) of v; whole 32-bit words go out at once.
  void put(uint32_t v, unsigned bits) {
    acc_ |= uint64_t(v & mask(bits)) << fill_;
    fill_ += bits;
    if (fill_ >= 32) flush_word();
  }
  // Pads to a byte boundary; returns bytes written (0 and !ok() on overflow).
  std::size_t finish() {
    while (fill_ > 0) flush_byte();
    return ok_ ? pos_ : 0;
  }
  bool ok() const { return ok_; }

  // The low `bits` (<= 64) of v, which holds nothing above them.
  void put_wide(uint64_t v, unsigned bits) {
    put(uint32_t(v), bits < 32 ? bits : 32);
    if (bits > 32) put(uint32_t(v >> 32), bits - 32);
  }

  // Runs emit(sink) with a sink whose put_wide() writes what this writer's
  // would, without the end-of-buffer check and without a branch: when the
  // buffer has room for max_bits more (and a word of slack), the sink keeps
  // a 64-bit accumulator in registers and stores the whole word after every
  // put (rewriting the same bytes until the word is full). Otherwise emit
  // gets *this.
  template <typename Emit>
  void put_block(std::size_t max_bits, Emit&& emit) {
    if (!ok_ || out_.size() - pos_ < max_bits / 8 + 16) return emit(*this);
    UncheckedSink sink{acc_, fill_, out_.data() + pos_};
    emit(sink);
    if (sink.fill >= 32) {  // this writer holds under 32 bits: hand over the low word as written
      for (int i = 0; i < 4; ++i) sink.next[i] = std::byte(uint8_t(sink.acc >> (8 * i)));
      sink.next += 4;
      sink.acc >>= 32;
      sink.fill -= 32;
    }
    pos_ = std::size_t(sink.next - out_.data());
    acc_ = sink.acc;
    fill_ = sink.fill;
  }

 private:
  struct UncheckedSink {
    uint64_t acc;
    unsigned fill;  // < 64
    std::byte* next;
    [[gnu::always_inline]] void put_wide(uint64_t v, unsigned bits) {
      const uint64_t word = acc | v << fill;
      for (int i = 0; i < 8; ++i) next[i] = std::byte(uint8_t(word >> (8 * i)));
      const unsigned total = fill + bits;
      const bool full = total >= 64;
      const uint64_t carry = (v >> 1) >> (63 - fill);  // v's bits past the word (none when fill = 0)
      next += full ? 8 : 0;
      acc = full ? carry : word;
      fill = total & 63;
    }
  };

  static uint64_t mask(unsigned bits) { return bits >= 32 ? 0xFFFFFFFFull : ((1ull << bits) - 1); }
  void flush_word() {
    if (out_.size() - pos_ < 4) {
      while (fill_ >= 8) flush_byte();
      return;
    }
    for (int i = 0; i < 4; ++i) out_[pos_ + i] = std::byte(uint8_t(acc_ >> (8 * i)));
    pos_ += 4;
    acc_ >>= 32;
    fill_ -= 32;
  }
  void flush_byte() {
    if (pos_ < out_.size()) out_[pos_++] = std::byte(uint8_t(acc_));
    else ok_ = false;
    acc_ >>= 8;
    fill_ = fill_ >= 8 ? fill_ - 8 : 0;
  }

  std::span<std::byte> out_;
  std::size_t pos_ = 0;
  uint64_t acc_ = 0;
  unsigned fill_ = 0;
  bool ok_ = true;
};

// Counts what a BitWriter would write (the measure side of the templated
// writers: PROTOCOL.md sizes without a buffer).
class BitCounter {
 public:
  void put(uint32_t, unsigned bits) { bits_ += bits; }
  void put_wide(uint64_t, unsigned bits) { bits_ += bits; }
  std::size_t finish() const { return (bits_ + 7) / 8; }
  bool ok() const { return true; }

 private:
  std::size_t bits_ = 0;
};

class BitReader {
 public:
  explicit BitReader(std::span<const std::byte> in) : in_(in) {}

  // Reads `bits` (<= 32); false (and stays false) past the end.
  bool get(unsigned bits, uint32_t& v) {
    uint64_t wide;
    const bool got = get_wide(bits, wide);
    v = uint32_t(wide);
    return got;
  }
  // The most get_wide reads at once: a 64-bit window less a byte's offset.
  static constexpr unsigned kMaxWideBits = 56;
  // Reads `bits` (<= kMaxWideBits) in one value: one 64-bit window at the bit
  // position, not a byte per loop turn; false (and stays false) past the end.
  bool get_wide(unsigned bits, uint64_t& v) {
    if (!ok_ || bits > in_.size() * 8 - bit_) {
      v = 0;
      return ok_ = false;
    }
    v = (window(bit_ / 8) >> (bit_ % 8)) & ((1ull << bits) - 1);  // bit_ % 8 + bits <= 63
    bit_ += bits;
    return true;
  }
  bool ok() const { return ok_; }
  // Bytes consumed, counting a partly read byte as consumed.
  std::size_t bytes_consumed() const { return (bit_ + 7) / 8; }

 private:
  // Bytes [p, p + 8) as a little-endian word, zero past the end: one load
  // (g++ 12 does not fold the byte loop into it) except in the last 7 bytes.
  uint64_t window(std::size_t p) const {
    uint64_t w = 0;
    if (in_.size() - p >= 8) {
      std::memcpy(&w, in_.data() + p, 8);
      if constexpr (std::endian::native == std::endian::big) w = __builtin_bswap64(w);
      return w;
    }
    for (std::size_t i = 0; p + i < in_.size(); ++i) w |= uint64_t(uint8_t(in_[p + i])) << (8 * i);
    return w;
  }

  std::span<const std::byte> in_;
  std::size_t bit_ = 0;
  bool ok_ = true;
};

}  // namespace posecast::proto
