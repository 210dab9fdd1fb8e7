#pragma once
// Bit-packed fields (TRS_Q): bit i of the stream is bit (i mod 8) of byte
// (i / 8); each value is written least significant bit first. The stream ends
// on a byte boundary (zero padding).
#include <cstddef>
#include <cstdint>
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
    while (fill_ < bits) {
      if (pos_ >= in_.size()) return ok_ = false;
      acc_ |= uint64_t(uint8_t(in_[pos_++])) << fill_;
      fill_ += 8;
    }
    v = uint32_t(acc_ & (bits >= 32 ? 0xFFFFFFFFull : ((1ull << bits) - 1)));
    acc_ >>= bits;
    fill_ -= bits;
    return ok_;
  }
  bool ok() const { return ok_; }
  // Bytes consumed, counting a partly read byte as consumed.
  std::size_t bytes_consumed() const { return pos_; }

  // Reads `bits` (<= 56) in one value; false (and stays false) past the end.
  bool get_wide(unsigned bits, uint64_t& v) {
    uint32_t lo = 0, hi = 0;
    const bool got = get(bits < 32 ? bits : 32, lo) && (bits <= 32 || get(bits - 32, hi));
    v = uint64_t(lo) | uint64_t(hi) << 32;
    return got;
  }

  // Returns read(source) for a source whose get_wide() reads what this
  // reader's would: when at least max_bits (and a word of slack) remain, an
  // unchecked one that loads a 64-bit window at the bit position per field
  // instead of a byte per loop turn; otherwise *this.
  template <typename Read>
  bool get_block(std::size_t max_bits, Read&& read) {
    if (!ok_ || in_.size() - pos_ < max_bits / 8 + 8) return read(*this);
    UncheckedSource source{in_.data(), pos_ * 8 - fill_};
    const bool got = read(source);
    pos_ = (source.bit + 7) / 8;
    fill_ = unsigned(pos_ * 8 - source.bit);  // < 8: the unread high bits of the last byte read
    acc_ = fill_ ? uint64_t(uint8_t(in_[pos_ - 1])) >> (8 - fill_) : 0;
    return got;
  }

 private:
  struct UncheckedSource {
    const std::byte* in;
    std::size_t bit;
    [[gnu::always_inline]] bool get_wide(unsigned bits, uint64_t& v) {
      const std::byte* p = in + bit / 8;
      uint64_t window = 0;
      for (int i = 0; i < 8; ++i) window |= uint64_t(uint8_t(p[i])) << (8 * i);
      v = (window >> (bit % 8)) & (~0ull >> (64 - bits));  // bits in [1, 56]
      bit += bits;
      return true;
    }
  };


  std::span<const std::byte> in_;
  std::size_t pos_ = 0;
  uint64_t acc_ = 0;
  unsigned fill_ = 0;
  bool ok_ = true;
};

}  // namespace posecast::proto
