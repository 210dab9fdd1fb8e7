#pragma once
// Clip time (CONVENTIONS.md 6): seconds; loop wraps modulo the duration,
// floored so the result is in [0, duration) also for negative t and after the
// conversion to float; clamp holds the ends; a zero-length clip always
// samples at 0.
#include <cmath>

namespace posecast::anim {

enum class WrapMode { kLoop, kClamp };

inline float wrap_time(double t, double duration, WrapMode mode) {
  if (!(duration > 0)) return 0.0f;
  if (mode == WrapMode::kClamp) return float(t < 0 ? 0.0 : (t > duration ? duration : t));
  // A time already in range is kept as it is, so wrapping is idempotent.
  double r = t >= 0 && t < duration ? t : t - std::floor(t / duration) * duration;
  if (r >= duration || r < 0) r = 0;  // rounding at the boundary
  // Rounding to the nearest float can reach the duration itself (2 - 1e-9
  // becomes 2.0f). The float below it is then the nearest in range: float(r)
  // was the nearest to r, so its predecessor lies in [0, r].
  const float wrapped = float(r);
  return double(wrapped) < duration ? wrapped : std::nextafter(wrapped, 0.0f);
}

// Per-avatar clock: advances by rate * dt unless paused. Kept in double so a
// server running for days does not lose sub-millisecond resolution.
struct PlaybackClock {
  double time = 0;  // unwrapped seconds since the clip started (incl. phase)
  double rate = 1;
  bool paused = false;
  WrapMode mode = WrapMode::kLoop;

  void advance(double dt) {
    if (!paused) time += rate * dt;
  }
  float sample_time(double duration) const { return wrap_time(time, duration, mode); }
};

}  // namespace posecast::anim
