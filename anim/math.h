#pragma once
// posecast maths: the one place the conventions of anim/ are written down.
//
// Convention (matches glTF, so the glTF boundary needs no transpose):
//  * Column vectors: a point p is transformed as p' = M * p.
//  * A joint's transform is specified as TRS and applied as the matrix
//    M = T * R * S (scale first, then rotation, then translation).
//  * Hierarchy: world(child) = world(parent) * local(child).
//  * Mat34 is an affine 3x4 matrix stored as three rows of four floats
//    (row r = [m_r0 m_r1 m_r2 t_r]); m(r, c) therefore uses column-vector
//    indices exactly as the paper prints them. The implicit fourth row is
//    (0, 0, 0, 1). Rows are 16-byte aligned so SSE loads one row per register.
//  * At every boundary (JSON, wire, glTF) matrices are glTF's column-major
//    4x4 (to_column_major) or the 12-float 4x3 form: x axis, y axis, z axis,
//    translation (to_columns_4x3), which is byte for byte the paper's
//    row-vector 4x3 matrix stored row by row.
//  * Quaternions are [x, y, z, w], unit length; q and -q are the same
//    rotation. Emitted quaternions have w >= 0 (canonical()).
#include <cmath>
#include <cstdint>

namespace posecast::anim {

struct Vec3 {
  float x = 0, y = 0, z = 0;
};

struct Quat {
  float x = 0, y = 0, z = 0, w = 1;
};

struct Transform {
  Vec3 translation{};
  Quat rotation{};
  Vec3 scale{1, 1, 1};
};

struct alignas(16) Mat34 {
  float m[12] = {1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0};
  float& operator()(int r, int c) { return m[r * 4 + c]; }
  float operator()(int r, int c) const { return m[r * 4 + c]; }
};

inline constexpr float kPi = 3.14159265358979323846f;

// ---- Vec3 ------------------------------------------------------------------
inline Vec3 operator+(Vec3 a, Vec3 b) { return {a.x + b.x, a.y + b.y, a.z + b.z}; }
inline Vec3 operator-(Vec3 a, Vec3 b) { return {a.x - b.x, a.y - b.y, a.z - b.z}; }
inline Vec3 operator*(Vec3 a, float s) { return {a.x * s, a.y * s, a.z * s}; }
inline Vec3 operator*(float s, Vec3 a) { return a * s; }
inline float dot(Vec3 a, Vec3 b) { return a.x * b.x + a.y * b.y + a.z * b.z; }
inline Vec3 cross(Vec3 a, Vec3 b) {
  return {a.y * b.z - a.z * b.y, a.z * b.x - a.x * b.z, a.x * b.y - a.y * b.x};
}
inline float length(Vec3 a) { return std::sqrt(dot(a, a)); }
inline Vec3 lerp(Vec3 a, Vec3 b, float t) { return a + (b - a) * t; }

// ---- Quaternion (the paper's operations) -----------------------------------
inline Quat add(Quat a, Quat b) { return {a.x + b.x, a.y + b.y, a.z + b.z, a.w + b.w}; }
inline Quat scale(Quat a, float s) { return {a.x * s, a.y * s, a.z * s, a.w * s}; }
inline float dot(Quat a, Quat b) { return a.x * b.x + a.y * b.y + a.z * b.z + a.w * b.w; }
inline float length(Quat a) { return std::sqrt(dot(a, a)); }
inline Quat conjugate(Quat q) { return {-q.x, -q.y, -q.z, q.w}; }
// q^-1 = conj(q) / |q|^2; valid for any non-zero quaternion.
inline Quat inverse(Quat q) { return scale(conjugate(q), 1.0f / dot(q, q)); }

// (a, u)(b, v) = (ab - u.v, av + bu + u x v). The product applies b first, then a.
inline Quat multiply(Quat p, Quat q) {
  const Vec3 u{p.x, p.y, p.z}, v{q.x, q.y, q.z};
  const Vec3 xyz = v * p.w + u * q.w + cross(u, v);
  return {xyz.x, xyz.y, xyz.z, p.w * q.w - dot(u, v)};
}

inline Quat normalize(Quat q) { return scale(q, 1.0f / length(q)); }
// The representative with w >= 0 (CONVENTIONS.md 3).
inline Quat canonical(Quat q) { return q.w < 0 ? scale(q, -1.0f) : q; }

// (cos a/2, sin a/2 * u) for a unit axis u and angle a in radians.
inline Quat quat_from_axis_angle(Vec3 axis, float angle) {
  const Vec3 u = axis * (1.0f / length(axis));
  const float s = std::sin(angle * 0.5f);
  return {u.x * s, u.y * s, u.z * s, std::cos(angle * 0.5f)};
}

// Spherical angles (CONVENTIONS.md 4): axis = (cos lat sin lon, sin lat, cos lat cos lon).
inline Quat quat_from_spherical(float latitude, float longitude, float angle) {
  const Vec3 axis{std::cos(latitude) * std::sin(longitude), std::sin(latitude),
                  std::cos(latitude) * std::cos(longitude)};
  const float s = std::sin(angle * 0.5f);
  return {axis.x * s, axis.y * s, axis.z * s, std::cos(angle * 0.5f)};
}

// v' = q v q^-1, expanded (v + 2w(u x v) + 2u x (u x v)) for a unit q.
inline Vec3 rotate(Quat q, Vec3 v) {
  const Vec3 u{q.x, q.y, q.z};
  const Vec3 t = cross(u, v) * 2.0f;
  return v + t * q.w + cross(u, t);
}

// Normalised linear interpolation along the shortest arc.
inline Quat nlerp(Quat a, Quat b, float t) {
  if (dot(a, b) < 0) b = scale(b, -1.0f);
  return normalize(add(scale(a, 1 - t), scale(b, t)));
}

// Spherical linear interpolation along the shortest arc (exact, uses trig).
Quat slerp(Quat a, Quat b, float t);

// Rotation angle between two unit quaternions in radians, in [0, pi]; q ~ -q.
float angle_between(Quat a, Quat b);

// ---- Matrices --------------------------------------------------------------
// M = T * R * S (inline: model space calls it once per joint per tick).
[[gnu::always_inline]] inline Mat34 matrix_from_transform(const Transform& tr) {
  const Quat q = tr.rotation;
  const float xx = q.x * q.x, yy = q.y * q.y, zz = q.z * q.z;
  const float xy = q.x * q.y, xz = q.x * q.z, yz = q.y * q.z;
  const float wx = q.w * q.x, wy = q.w * q.y, wz = q.w * q.z;
  const Vec3 s = tr.scale;
  Mat34 m;
  // Column c of R times scale component c (R * S), translation in column 3.
  m(0, 0) = (1 - 2 * (yy + zz)) * s.x;
  m(0, 1) = (2 * (xy - wz)) * s.y;
  m(0, 2) = (2 * (xz + wy)) * s.z;
  m(0, 3) = tr.translation.x;
  m(1, 0) = (2 * (xy + wz)) * s.x;
  m(1, 1) = (1 - 2 * (xx + zz)) * s.y;
  m(1, 2) = (2 * (yz - wx)) * s.z;
  m(1, 3) = tr.translation.y;
  m(2, 0) = (2 * (xz - wy)) * s.x;
  m(2, 1) = (2 * (yz + wx)) * s.y;
  m(2, 2) = (1 - 2 * (xx + yy)) * s.z;
  m(2, 3) = tr.translation.z;
  return m;
}

// world = parent * local (scalar reference; SSE paths live in simd*.h).
Mat34 multiply(const Mat34& a, const Mat34& b);
float determinant3(const Mat34& m);
Vec3 transform_point(const Mat34& m, Vec3 p);
// Inverse of an affine matrix; the 3x3 part must be invertible.
Mat34 inverse_affine(const Mat34& m);

// glTF boundary: column-major 4x4 (16 floats), translation in 12..14.
void to_column_major(const Mat34& m, float out[16]);
Mat34 from_column_major(const float in[16]);
// 4x3 wire form: x axis, y axis, z axis, translation (12 floats).
void to_columns_4x3(const Mat34& m, float out[12]);
Mat34 from_columns_4x3(const float in[12]);

// The paper's matrix -> TRS: scale = lengths of the basis vectors, normalise
// them, then the trace method (branching on the largest diagonal element when
// T = trace + 1 is not above 1, where the trace branch loses precision). A negative determinant negates the x scale
// first (CONVENTIONS.md 2). Shear is not representable: the result is the TRS
// of the orthonormalised-by-length basis. Returned rotation has w >= 0.
Transform decompose(const Mat34& m);
// The trace method alone, on a rotation matrix given by its 3x3 part.
Quat quat_from_rotation_matrix(const Mat34& r);

}  // namespace posecast::anim
