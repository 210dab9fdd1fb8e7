// pose_math.js: turns any decoded POSE (posecast.js) into what the viewer plays, per node
// local TRS, and what it reports, per joint world matrices.
//
// Conventions as posecast.js and PROTOCOL.md §1: matrices are glTF column-major 4x4 in a
// Float32Array at an offset (translation in elements 12..14, fourth row 0 0 0 1), p' = M·p,
// local = T·R·S, world(child) = world(parent)·local(child); quaternions [x, y, z, w] with
// w ≥ 0; a TRS is 10 floats: t xyz, r xyzw, s xyz.
//
// Decomposition is the paper's (../shared/CONVENTIONS.md §2): scale = lengths of the three
// basis vectors, a negative determinant negates the x scale, normalise, trace method. A
// matrix with shear loses it (TRS cannot carry shear; model and palette frames may hold some).
//
// No allocation after construction: every array is sized by the SKELETON.

import { SPACE } from './posecast.js';

/** out[oo..oo+10) = TRS of the affine matrix M[mo..mo+16) (the paper's decomposition). */
export function decomposeAffine(out, oo, M, mo) {
  let ax = M[mo], ay = M[mo + 1], az = M[mo + 2];
  let bx = M[mo + 4], by = M[mo + 5], bz = M[mo + 6];
  let cx = M[mo + 8], cy = M[mo + 9], cz = M[mo + 10];
  // Math.sqrt of the sum, not Math.hypot: hypot's overflow care costs several times as much in
  // V8, and joint axes are nowhere near 1e154.
  let sx = Math.sqrt(ax * ax + ay * ay + az * az);
  const sy = Math.sqrt(bx * bx + by * by + bz * bz), sz = Math.sqrt(cx * cx + cy * cy + cz * cz);
  const det = ax * (by * cz - bz * cy) - bx * (ay * cz - az * cy) + cx * (ay * bz - az * by);
  if (det < 0) sx = -sx;
  // A zero-length axis (a collapsed joint) keeps its direction undefined: take the identity
  // column there so the rotation stays a rotation.
  if (sx !== 0) { ax /= sx; ay /= sx; az /= sx; } else { ax = 1; ay = 0; az = 0; }
  if (sy !== 0) { bx /= sy; by /= sy; bz /= sy; } else { bx = 0; by = 1; bz = 0; }
  if (sz !== 0) { cx /= sz; cy /= sz; cz /= sz; } else { cx = 0; cy = 0; cz = 1; }
  // Trace method on R = [a b c] (columns); R[row][col]: m00 = ax, m10 = ay, m01 = bx, ...
  const trace = ax + by + cz;
  let x, y, z, w;
  if (trace > 0) {
    const s = 0.5 / Math.sqrt(trace + 1);
    w = 0.25 / s; x = (bz - cy) * s; y = (cx - az) * s; z = (ay - bx) * s;
  } else if (ax > by && ax > cz) {
    const s = 2 * Math.sqrt(1 + ax - by - cz);
    w = (bz - cy) / s; x = 0.25 * s; y = (bx + ay) / s; z = (cx + az) / s;
  } else if (by > cz) {
    const s = 2 * Math.sqrt(1 + by - ax - cz);
    w = (cx - az) / s; x = (bx + ay) / s; y = 0.25 * s; z = (cy + bz) / s;
  } else {
    const s = 2 * Math.sqrt(1 + cz - ax - by);
    w = (ay - bx) / s; x = (cx + az) / s; y = (cy + bz) / s; z = 0.25 * s;
  }
  let n = 1 / Math.sqrt(x * x + y * y + z * z + w * w);
  if (w < 0) n = -n;
  out[oo] = M[mo + 12]; out[oo + 1] = M[mo + 13]; out[oo + 2] = M[mo + 14];
  out[oo + 3] = x * n; out[oo + 4] = y * n; out[oo + 5] = z * n; out[oo + 6] = w * n;
  out[oo + 7] = sx; out[oo + 8] = sy; out[oo + 9] = sz;
}

/** out[oo..] = A[ao..] · B[bo..], affine (out must not alias either input matrix). */
export function mulAffine(out, oo, A, ao, B, bo) {
  for (let col = 0; col < 4; col++) {
    const b0 = B[bo + col * 4], b1 = B[bo + col * 4 + 1], b2 = B[bo + col * 4 + 2];
    for (let r = 0; r < 3; r++) {
      out[oo + col * 4 + r] = A[ao + r] * b0 + A[ao + 4 + r] * b1 + A[ao + 8 + r] * b2 + (col === 3 ? A[ao + 12 + r] : 0);
    }
  }
  out[oo + 3] = 0; out[oo + 7] = 0; out[oo + 11] = 0; out[oo + 15] = 1;
}

/**
 * out[oo..] = inverse of the affine M[mo..]. Returns false (out untouched) for a singular
 * 3x3 part, which no valid joint has; the caller reports it.
 */
export function invertAffine(out, oo, M, mo) {
  const a = M[mo], b = M[mo + 4], c = M[mo + 8];
  const d = M[mo + 1], e = M[mo + 5], f = M[mo + 9];
  const g = M[mo + 2], h = M[mo + 6], i = M[mo + 10];
  const A = e * i - f * h, B = -(d * i - f * g), C = d * h - e * g;
  const det = a * A + b * B + c * C;
  if (!(Math.abs(det) > 1e-30)) return false;
  const k = 1 / det;
  const r00 = A * k, r01 = -(b * i - c * h) * k, r02 = (b * f - c * e) * k;
  const r10 = B * k, r11 = (a * i - c * g) * k, r12 = -(a * f - c * d) * k;
  const r20 = C * k, r21 = -(a * h - b * g) * k, r22 = (a * e - b * d) * k;
  const tx = M[mo + 12], ty = M[mo + 13], tz = M[mo + 14];
  out[oo] = r00; out[oo + 1] = r10; out[oo + 2] = r20; out[oo + 3] = 0;
  out[oo + 4] = r01; out[oo + 5] = r11; out[oo + 6] = r21; out[oo + 7] = 0;
  out[oo + 8] = r02; out[oo + 9] = r12; out[oo + 10] = r22; out[oo + 11] = 0;
  out[oo + 12] = -(r00 * tx + r01 * ty + r02 * tz);
  out[oo + 13] = -(r10 * tx + r11 * ty + r12 * tz);
  out[oo + 14] = -(r20 * tx + r21 * ty + r22 * tz);
  out[oo + 15] = 1;
  return true;
}

/** out[oo..] = T·R·S of the TRS at L[lo..lo+10). */
export function composeTRS(out, oo, L, lo) {
  const x = L[lo + 3], y = L[lo + 4], z = L[lo + 5], w = L[lo + 6];
  const sx = L[lo + 7], sy = L[lo + 8], sz = L[lo + 9];
  out[oo] = (1 - 2 * (y * y + z * z)) * sx; out[oo + 1] = 2 * (x * y + w * z) * sx; out[oo + 2] = 2 * (x * z - w * y) * sx; out[oo + 3] = 0;
  out[oo + 4] = 2 * (x * y - w * z) * sy; out[oo + 5] = (1 - 2 * (x * x + z * z)) * sy; out[oo + 6] = 2 * (y * z + w * x) * sy; out[oo + 7] = 0;
  out[oo + 8] = 2 * (x * z + w * y) * sz; out[oo + 9] = 2 * (y * z - w * x) * sz; out[oo + 10] = (1 - 2 * (x * x + y * y)) * sz; out[oo + 11] = 0;
  out[oo + 12] = L[lo]; out[oo + 13] = L[lo + 1]; out[oo + 14] = L[lo + 2]; out[oo + 15] = 1;
}

/**
 * Per avatar: the SKELETON's structure and scratch space to turn a decoded pose result
 * (posecast.js StreamDecoder, any encoding and space) into
 *   locals(result)     Float32Array(10·nodes), per node local TRS in SKELETON order
 *   jointWorld(result) Float32Array(16·joints), per joint world matrix in skin order
 * Both return arrays owned by the adapter, overwritten by the next call.
 *
 * Model and palette frames carry joints only (§5): a helper node's local is taken as its rest
 * pose, and a joint's local is inverse(world(parent))·world(joint), so a helper's animation,
 * which such a frame cannot show, ends up in the joints below it and the world pose is kept.
 */
export class PoseAdapter {
  constructor(skeleton) {
    const N = skeleton.nodes.length, J = skeleton.joints.length;
    this.N = N; this.J = J;
    this.parents = Int16Array.from(skeleton.nodes, (n) => n.parent);
    this.nodeJoint = Int16Array.from(skeleton.nodes, (n) => n.joint);
    this.jointNode = Uint16Array.from(skeleton.joints, (j) => j.node);
    this.rest = new Float32Array(N * 10);
    skeleton.nodes.forEach((n, i) => {
      this.rest.set(n.translation, i * 10); this.rest.set(n.rotation, i * 10 + 3); this.rest.set(n.scale, i * 10 + 7);
    });
    this.restMatrices = new Float32Array(N * 16);
    for (let i = 0; i < N; i++) composeTRS(this.restMatrices, i * 16, this.rest, i * 10);
    // bindWorld[j] = inverse(inverse_bind[j]): palette · bindWorld gives the joint's world.
    this.bindWorld = new Float32Array(J * 16);
    const ib = new Float32Array(16);
    this.singularBind = -1;
    skeleton.joints.forEach((jt, j) => {
      for (let col = 0; col < 4; col++) for (let r = 0; r < 3; r++) ib[col * 4 + r] = jt.inverseBind[col * 3 + r];
      ib[15] = 1;
      if (!invertAffine(this.bindWorld, j * 16, ib, 0) && this.singularBind < 0) this.singularBind = j;
    });
    this.localsOut = new Float32Array(N * 10);
    this.jointWorldOut = new Float32Array(J * 16);
    this.nodeWorld = new Float32Array(N * 16);
    this.scratch = new Float32Array(32); // [0, 16): inverse(world(parent)); [16, 32): a local matrix
  }

  /** Per joint world matrices of a decoded pose. */
  jointWorld(result) {
    if (result.jointWorld !== null) { this.jointWorldOut.set(result.jointWorld); return this.jointWorldOut; }
    const P = result.palette, out = this.jointWorldOut;
    for (let j = 0; j < this.J; j++) mulAffine(out, j * 16, P, j * 16, this.bindWorld, j * 16);
    return out;
  }

  /** Per node local TRS of a decoded pose. */
  locals(result) {
    const out = this.localsOut;
    if (result.locals !== null) { out.set(result.locals); return out; }
    if (result.header.space === SPACE.LOCAL) {
      for (let i = 0; i < this.N; i++) decomposeAffine(out, i * 10, result.localMatrices, i * 16);
      return out;
    }
    const JW = this.jointWorld(result), W = this.nodeWorld, S = this.scratch;
    for (let i = 0; i < this.N; i++) {
      const par = this.parents[i], j = this.nodeJoint[i];
      if (j >= 0) W.set(JW.subarray(j * 16, j * 16 + 16), i * 16);
      else if (par < 0) W.set(this.restMatrices.subarray(i * 16, i * 16 + 16), i * 16);
      else mulAffine(W, i * 16, W, par * 16, this.restMatrices, i * 16);
      if (j < 0) { out.set(this.rest.subarray(i * 10, i * 10 + 10), i * 10); continue; }
      if (par < 0) { decomposeAffine(out, i * 10, W, i * 16); continue; }
      // A singular parent (a joint scaled to zero) cannot be undone: keep the rest pose.
      if (!invertAffine(S, 0, W, par * 16)) { out.set(this.rest.subarray(i * 10, i * 10 + 10), i * 10); continue; }
      mulAffine(S, 16, S, 0, W, i * 16);
      decomposeAffine(out, i * 10, S, 16);
    }
    return out;
  }
}

// ---------------------------------------------------------------------------------------
// Interpolation.

/**
 * out[oo..oo+10) = the TRS between A[ao..] (u = 0) and B[bo..] (u = 1): translation and scale
 * lerped, rotation slerped along the shorter arc (q and −q are one rotation), w ≥ 0.
 */
export function interpolateTRS(out, oo, A, ao, B, bo, u) {
  for (let k = 0; k < 3; k++) {
    out[oo + k] = A[ao + k] + (B[bo + k] - A[ao + k]) * u;
    out[oo + 7 + k] = A[ao + 7 + k] + (B[bo + 7 + k] - A[ao + 7 + k]) * u;
  }
  const ax = A[ao + 3], ay = A[ao + 4], az = A[ao + 5], aw = A[ao + 6];
  let bx = B[bo + 3], by = B[bo + 4], bz = B[bo + 5], bw = B[bo + 6];
  let dot = ax * bx + ay * by + az * bz + aw * bw;
  if (dot < 0) { dot = -dot; bx = -bx; by = -by; bz = -bz; bw = -bw; }
  let ka, kb;
  if (dot > 0.9995) { ka = 1 - u; kb = u; } // nearly equal: lerp, normalised below
  else {
    const theta = Math.acos(dot), sin = Math.sin(theta);
    ka = Math.sin((1 - u) * theta) / sin; kb = Math.sin(u * theta) / sin;
  }
  const x = ka * ax + kb * bx, y = ka * ay + kb * by, z = ka * az + kb * bz, w = ka * aw + kb * bw;
  let n = 1 / Math.sqrt(x * x + y * y + z * z + w * w);
  if (w < 0) n = -n;
  out[oo + 3] = x * n; out[oo + 4] = y * n; out[oo + 5] = z * n; out[oo + 6] = w * n;
}

// ---------------------------------------------------------------------------------------
// Root motion (PROTOCOL.md §6).

/**
 * out[oo..oo+10) = the TRS of a root-moved frame's world transform {x, y, z, yaw}:
 * translation (x, y, z), rotation Ry(yaw) = (0, sin(yaw/2), 0, cos(yaw/2)) (yaw > 0 turns +Z
 * towards +X), scale 1; the identity for world = null (a frame without root motion). The
 * in-place pose drawn under it stands where the stream says: world(node) = T·Ry·model(node).
 * As a TRS it interpolates between frames like any node.
 */
export function worldTRS(out, oo, world) {
  const x = world ? world.x : 0, y = world ? world.y : 0, z = world ? world.z : 0, yaw = world ? world.yaw : 0;
  out[oo] = x; out[oo + 1] = y; out[oo + 2] = z;
  out[oo + 3] = 0; out[oo + 4] = Math.sin(yaw / 2); out[oo + 5] = 0; out[oo + 6] = Math.cos(yaw / 2);
  out[oo + 7] = 1; out[oo + 8] = 1; out[oo + 9] = 1;
}
