#include "anim/root_motion.h"

#include <cmath>
#include <limits>

#include "anim/sampling.h"

namespace posecast::anim {

namespace {

constexpr double kPiD = 3.14159265358979323846;
// Whole loops one delta may span: far beyond any tick (rate 1000 for a clip
// of a millisecond is 33,000 a tick at 30 Hz), small enough for an int64.
constexpr double kMaxLoops = double(int64_t(1) << 40);

// Unwrapped time T as loop index n and clip time r in [0, D), r as the f32
// the Mixer samples at (wrap_time), with n adjusted where rounding moved r
// across an end of the clip.
struct LoopTime {
  double loop = 0;
  float time = 0;
};

LoopTime split(double t, double duration) {
  double n = std::floor(t / duration);
  double r = t - n * duration;
  if (r >= duration) r -= duration, n += 1;
  if (r < 0) r += duration, n -= 1;
  if (r < 0) r = 0;  // t / duration rounded below: the start of loop n
  float f = float(r);
  if (double(f) >= duration) f = std::nextafter(float(duration), 0.0f);
  return {n, f};
}

PlanarMotion frame_at(const Clip& clip, int root, float t) { return planar_frame(sample_node(clip, std::size_t(root), t)); }

}  // namespace

const char* to_string(RootMotionMode m) {
  switch (m) {
    case RootMotionMode::kOff: return "off";
    case RootMotionMode::kInPlace: return "in_place";
    case RootMotionMode::kApply: return "apply";
  }
  return "off";
}

std::optional<RootMotionMode> parse_root_motion_mode(std::string_view s) {
  if (s == "off") return RootMotionMode::kOff;
  if (s == "in_place") return RootMotionMode::kInPlace;
  if (s == "apply") return RootMotionMode::kApply;
  return std::nullopt;
}

double wrap_angle(double a) {
  if (a > -kPiD && a <= kPiD) return a;
  a = std::remainder(a, 2 * kPiD);  // in [-pi, pi]
  return a <= -kPiD ? a + 2 * kPiD : a;
}

PlanarMotion compose(const PlanarMotion& a, const PlanarMotion& b) {
  const double c = std::cos(a.yaw), s = std::sin(a.yaw);
  return {a.x + c * b.x + s * b.z, a.z - s * b.x + c * b.z, wrap_angle(a.yaw + b.yaw)};
}

PlanarMotion inverse(const PlanarMotion& a) {
  const double c = std::cos(a.yaw), s = std::sin(a.yaw);
  // -(Ry(-yaw) * (x, z)).
  return {-(c * a.x - s * a.z), -(s * a.x + c * a.z), wrap_angle(-a.yaw)};
}

PlanarMotion power(const PlanarMotion& a, int64_t k) {
  PlanarMotion base = k < 0 ? inverse(a) : a;
  uint64_t n = k < 0 ? uint64_t(0) - uint64_t(k) : uint64_t(k);
  PlanarMotion out;
  // Square and multiply: powers of one transform commute, so the order of
  // the factors does not matter.
  while (n != 0) {
    if (n & 1) out = compose(out, base);
    base = compose(base, base);
    n >>= 1;
  }
  return out;
}

double yaw_of(const Quat& q) {
  if (q.y == 0 && q.w == 0) return 0;
  return wrap_angle(2 * std::atan2(double(q.y), double(q.w)));
}

PlanarMotion planar_frame(const Transform& root) {
  return {root.translation.x, root.translation.z, yaw_of(root.rotation)};
}

Transform make_in_place(const Transform& root) {
  const double half = 0.5 * yaw_of(root.rotation);
  const Quat untwist{0, float(-std::sin(half)), 0, float(std::cos(half))};
  Transform out = root;
  out.translation = {0, root.translation.y, 0};
  out.rotation = normalize(multiply(untwist, root.rotation));
  return out;
}

int root_motion_node(const Skeleton& s) {
  for (std::size_t n = 0; n < s.node_count(); ++n)
    if (s.node_joint[n] >= 0) return int(n);
  return -1;
}

bool RootMotionJob::Validate() const {
  bool valid = clip != nullptr && output != nullptr;
  if (!valid) return false;
  valid &= root >= 0 && std::size_t(root) < clip->node_count();
  valid &= std::isfinite(from) && std::isfinite(to);
  return valid;
}

bool RootMotionJob::Run() const {
  if (!Validate()) return false;
  const double d = clip->duration;
  if (!(d > 0)) {
    *output = {};
    return true;
  }
  if (wrap == WrapMode::kClamp) {
    const auto clamp = [d](double t) { return float(t < 0 ? 0.0 : t > d ? d : t); };
    *output = compose(inverse(frame_at(*clip, root, clamp(from))), frame_at(*clip, root, clamp(to)));
    return true;
  }
  const LoopTime a = split(from, d), b = split(to, d);
  const PlanarMotion m0 = frame_at(*clip, root, a.time), m1 = frame_at(*clip, root, b.time);
  if (a.loop == b.loop) {
    *output = compose(inverse(m0), m1);
    return true;
  }
  // M(r0)^-1 * M(0) * L^k * M(0)^-1 * M(r1), L = M(0)^-1 * M(D).
  const PlanarMotion start = frame_at(*clip, root, 0.0f), end = frame_at(*clip, root, clip->duration);
  const double loops = std::fmax(-kMaxLoops, std::fmin(kMaxLoops, b.loop - a.loop));
  const PlanarMotion whole = power(compose(inverse(start), end), int64_t(loops));
  *output = compose(compose(compose(inverse(m0), start), whole), compose(inverse(start), m1));
  return true;
}

}  // namespace posecast::anim
