#pragma once
// Little-endian field writers and readers over caller-owned buffers, written
// field by field (no struct memcpy; f32s copies a run of floats as they are
// on a little-endian host). Every read checks the remaining length before
// reading; a failed read leaves the reader failed and returns false.
#include <bit>
#include <cstddef>
#include <cstdint>
#include <cstring>
#include <span>
#include <string_view>

namespace posecast::proto {

class ByteWriter {
 public:
  explicit ByteWriter(std::span<std::byte> out) : out_(out) {}

  void u8(uint8_t v) { put(v, 1); }
  void u16(uint16_t v) { put(v, 2); }
  void u32(uint32_t v) { put(v, 4); }
  void u64(uint64_t v) { put(v, 8); }
  void i16(int16_t v) { put(uint16_t(v), 2); }
  void i32(int32_t v) { put(uint32_t(v), 4); }
  void f32(float v) { put(std::bit_cast<uint32_t>(v), 4); }
  // n floats, little-endian (CONVENTIONS.md), with one bound check: on a
  // little-endian host, their bytes as they are.
  void f32s(const float* v, std::size_t n) {
    if (!reserve(4 * n)) return;
    if constexpr (std::endian::native == std::endian::little) {
      std::memcpy(out_.data() + pos_, v, 4 * n);
      pos_ += 4 * n;
    } else {
      for (std::size_t i = 0; i < n; ++i) put(std::bit_cast<uint32_t>(v[i]), 4);
    }
  }
  void bytes(const void* p, std::size_t n) {
    if (!reserve(n)) return;
    std::memcpy(out_.data() + pos_, p, n);
    pos_ += n;
  }
  // u8 length + bytes; the caller keeps strings within kMaxStringBytes.
  void str8(std::string_view s) {
    u8(uint8_t(s.size()));
    bytes(s.data(), s.size());
  }

  std::size_t size() const { return pos_; }
  bool ok() const { return ok_; }  // false once a write would not fit
  std::span<std::byte> buffer() const { return out_; }

 private:
  bool reserve(std::size_t n) {
    if (!ok_ || out_.size() - pos_ < n) return ok_ = false;
    return true;
  }
  void put(uint64_t v, std::size_t n) {
    if (!reserve(n)) return;
    for (std::size_t i = 0; i < n; ++i) out_[pos_ + i] = std::byte(uint8_t(v >> (8 * i)));
    pos_ += n;
  }

  std::span<std::byte> out_;
  std::size_t pos_ = 0;
  bool ok_ = true;
};

class ByteReader {
 public:
  explicit ByteReader(std::span<const std::byte> in) : in_(in) {}

  bool u8(uint8_t& v) { return get(v); }
  bool u16(uint16_t& v) { return get(v); }
  bool u32(uint32_t& v) { return get(v); }
  bool u64(uint64_t& v) { return get(v); }
  bool i16(int16_t& v) {
    uint16_t u;
    if (!get(u)) return false;
    v = int16_t(u);
    return true;
  }
  bool i32(int32_t& v) {
    uint32_t u;
    if (!get(u)) return false;
    v = int32_t(u);
    return true;
  }
  bool f32(float& v) {
    uint32_t u;
    if (!get(u)) return false;
    v = std::bit_cast<float>(u);
    return true;
  }
  // n little-endian floats (ByteWriter::f32s) with one bound check.
  bool f32s(float* v, std::size_t n) {
    if (!ok_ || remaining() < 4 * n) return ok_ = false;
    if constexpr (std::endian::native == std::endian::little) {
      std::memcpy(v, in_.data() + pos_, 4 * n);
      pos_ += 4 * n;
    } else {
      for (std::size_t i = 0; i < n; ++i) f32(v[i]);
    }
    return true;
  }
  // A view of the next n bytes (no copy).
  bool bytes(std::size_t n, std::span<const std::byte>& out) {
    if (!ok_ || remaining() < n) return ok_ = false;
    out = in_.subspan(pos_, n);
    pos_ += n;
    return true;
  }
  bool str8(std::string_view& s) {
    uint8_t n;
    std::span<const std::byte> b;
    if (!u8(n) || !bytes(n, b)) return false;
    s = std::string_view(reinterpret_cast<const char*>(b.data()), b.size());
    return true;
  }

  std::size_t remaining() const { return in_.size() - pos_; }
  bool ok() const { return ok_; }

 private:
  template <typename T>
  bool get(T& v) {
    if (!ok_ || remaining() < sizeof(T)) return ok_ = false;
    uint64_t x = 0;
    for (std::size_t i = 0; i < sizeof(T); ++i) x |= uint64_t(uint8_t(in_[pos_ + i])) << (8 * i);
    v = T(x);
    pos_ += sizeof(T);
    return true;
  }

  std::span<const std::byte> in_;
  std::size_t pos_ = 0;
  bool ok_ = true;
};

}  // namespace posecast::proto
