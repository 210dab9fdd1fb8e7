#include "anim/math.h"

#include <algorithm>

namespace posecast::anim {

Quat slerp(Quat a, Quat b, float t) {
  float d = dot(a, b);
  if (d < 0) {  // shortest arc: q and -q are the same rotation
    b = scale(b, -1.0f);
    d = -d;
  }
  // Near-parallel inputs: sin(theta) -> 0 loses precision; the chord is the arc.
  if (d > 0.9995f) return nlerp(a, b, t);
  const float theta = std::acos(std::min(d, 1.0f));
  const float inv_sin = 1.0f / std::sin(theta);
  const float wa = std::sin((1 - t) * theta) * inv_sin;
  const float wb = std::sin(t * theta) * inv_sin;
  return add(scale(a, wa), scale(b, wb));
}

float angle_between(Quat a, Quat b) {
  // Relative rotation r = conj(a) b; its angle is 2 atan2(|r.xyz|, |r.w|),
  // which stays accurate for tiny angles where acos(dot) does not.
  const Quat r = multiply(conjugate(a), b);
  const float s = std::sqrt(r.x * r.x + r.y * r.y + r.z * r.z);
  return 2.0f * std::atan2(s, std::fabs(r.w));
}

Mat34 multiply(const Mat34& a, const Mat34& b) {
  Mat34 r;
  for (int i = 0; i < 3; ++i) {
    for (int j = 0; j < 4; ++j) {
      float v = a(i, 0) * b(0, j) + a(i, 1) * b(1, j) + a(i, 2) * b(2, j);
      if (j == 3) v += a(i, 3);
      r(i, j) = v;
    }
  }
  return r;
}

float determinant3(const Mat34& m) {
  return m(0, 0) * (m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1)) -
         m(0, 1) * (m(1, 0) * m(2, 2) - m(1, 2) * m(2, 0)) +
         m(0, 2) * (m(1, 0) * m(2, 1) - m(1, 1) * m(2, 0));
}

Vec3 transform_point(const Mat34& m, Vec3 p) {
  return {m(0, 0) * p.x + m(0, 1) * p.y + m(0, 2) * p.z + m(0, 3),
          m(1, 0) * p.x + m(1, 1) * p.y + m(1, 2) * p.z + m(1, 3),
          m(2, 0) * p.x + m(2, 1) * p.y + m(2, 2) * p.z + m(2, 3)};
}

Mat34 inverse_affine(const Mat34& m) {
  const float inv_det = 1.0f / determinant3(m);
  Mat34 r;
  r(0, 0) = (m(1, 1) * m(2, 2) - m(1, 2) * m(2, 1)) * inv_det;
  r(0, 1) = (m(0, 2) * m(2, 1) - m(0, 1) * m(2, 2)) * inv_det;
  r(0, 2) = (m(0, 1) * m(1, 2) - m(0, 2) * m(1, 1)) * inv_det;
  r(1, 0) = (m(1, 2) * m(2, 0) - m(1, 0) * m(2, 2)) * inv_det;
  r(1, 1) = (m(0, 0) * m(2, 2) - m(0, 2) * m(2, 0)) * inv_det;
  r(1, 2) = (m(0, 2) * m(1, 0) - m(0, 0) * m(1, 2)) * inv_det;
  r(2, 0) = (m(1, 0) * m(2, 1) - m(1, 1) * m(2, 0)) * inv_det;
  r(2, 1) = (m(0, 1) * m(2, 0) - m(0, 0) * m(2, 1)) * inv_det;
  r(2, 2) = (m(0, 0) * m(1, 1) - m(0, 1) * m(1, 0)) * inv_det;
  for (int i = 0; i < 3; ++i) {
    r(i, 3) = -(r(i, 0) * m(0, 3) + r(i, 1) * m(1, 3) + r(i, 2) * m(2, 3));
  }
  return r;
}

void to_column_major(const Mat34& m, float out[16]) {
  for (int c = 0; c < 4; ++c) {
    for (int r = 0; r < 3; ++r) out[c * 4 + r] = m(r, c);
    out[c * 4 + 3] = c == 3 ? 1.0f : 0.0f;
  }
}

Mat34 from_column_major(const float in[16]) {
  Mat34 m;
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 3; ++r) m(r, c) = in[c * 4 + r];
  return m;
}

void to_columns_4x3(const Mat34& m, float out[12]) {
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 3; ++r) out[c * 3 + r] = m(r, c);
}

Mat34 from_columns_4x3(const float in[12]) {
  Mat34 m;
  for (int c = 0; c < 4; ++c)
    for (int r = 0; r < 3; ++r) m(r, c) = in[c * 3 + r];
  return m;
}

Quat quat_from_rotation_matrix(const Mat34& r) {
  // The paper's trace method, indices as printed (column-vector), 0-based here.
  // It is evaluated in double, and the trace branch is taken when T > 1
  // (w > 1/2) rather than T > 0: near T = 0, S = 0.5 / sqrt(T) amplifies
  // rounding, while the largest-diagonal branches are well conditioned there.
  auto m = [&r](int i, int j) { return double(r(i, j)); };
  double x, y, z, w;
  const double trace = m(0, 0) + m(1, 1) + m(2, 2) + 1.0;
  if (trace > 1.0) {
    const double s = 0.5 / std::sqrt(trace);
    w = 0.25 / s;
    x = (m(2, 1) - m(1, 2)) * s;
    y = (m(0, 2) - m(2, 0)) * s;
    z = (m(1, 0) - m(0, 1)) * s;
  } else if (m(0, 0) >= m(1, 1) && m(0, 0) >= m(2, 2)) {
    const double s = std::sqrt(1.0 + m(0, 0) - m(1, 1) - m(2, 2)) * 2.0;  // s = 4|x|
    x = 0.25 * s;
    y = (m(0, 1) + m(1, 0)) / s;
    z = (m(0, 2) + m(2, 0)) / s;
    w = (m(2, 1) - m(1, 2)) / s;
  } else if (m(1, 1) >= m(2, 2)) {
    const double s = std::sqrt(1.0 + m(1, 1) - m(0, 0) - m(2, 2)) * 2.0;  // s = 4|y|
    x = (m(0, 1) + m(1, 0)) / s;
    y = 0.25 * s;
    z = (m(1, 2) + m(2, 1)) / s;
    w = (m(0, 2) - m(2, 0)) / s;
  } else {
    const double s = std::sqrt(1.0 + m(2, 2) - m(0, 0) - m(1, 1)) * 2.0;  // s = 4|z|
    x = (m(0, 2) + m(2, 0)) / s;
    y = (m(1, 2) + m(2, 1)) / s;
    z = 0.25 * s;
    w = (m(1, 0) - m(0, 1)) / s;
  }
  const double inv = 1.0 / std::sqrt(x * x + y * y + z * z + w * w);
  return canonical(Quat{float(x * inv), float(y * inv), float(z * inv), float(w * inv)});
}

Transform decompose(const Mat34& m) {
  Transform t;
  t.translation = {m(0, 3), m(1, 3), m(2, 3)};
  // Basis vectors are the columns in the column-vector convention (the rows
  // of the paper's row-vector matrix).
  double len[3];
  for (int c = 0; c < 3; ++c)
    len[c] = std::sqrt(double(m(0, c)) * m(0, c) + double(m(1, c)) * m(1, c) + double(m(2, c)) * m(2, c));
  if (determinant3(m) < 0) len[0] = -len[0];  // mirrored: put the reflection in x
  t.scale = {float(len[0]), float(len[1]), float(len[2])};
  Mat34 r = m;
  for (int c = 0; c < 3; ++c)
    for (int row = 0; row < 3; ++row) r(row, c) = len[c] != 0 ? float(m(row, c) / len[c]) : 0.0f;
  t.rotation = quat_from_rotation_matrix(r);
  return t;
}

}  // namespace posecast::anim
