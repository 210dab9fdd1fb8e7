// node --test web/test/
// pose_math.js against closed forms and PROTOCOL.md §9's worked example (its pose stated in
// prose: the hip turned 90° about Z and moved to (0, 0.5, 0), the knee at rest).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { StreamDecoder, MSG, _internal } from '../posecast.js';
import { frame, poseMat43Body } from '../bench/encoder.js';
import { decomposeAffine, invertAffine, mulAffine, PoseAdapter, interpolateTRS, worldTRS } from '../pose_math.js';

const S = Math.SQRT1_2;
/** Column-major 4x4 from columns x axis, y axis, z axis, translation. */
const m44 = (x, y, z, t) => Float32Array.from([...x, 0, ...y, 0, ...z, 0, ...t, 1]);
const to43 = (m) => [0, 1, 2, 4, 5, 6, 8, 9, 10, 12, 13, 14].map((k) => m[k]);

function near(actual, expected, tol, what) {
  assert.equal(actual.length, expected.length, `${what}: length`);
  for (let i = 0; i < expected.length; i++) {
    assert.ok(Math.abs(actual[i] - expected[i]) <= tol, `${what}[${i}] = ${actual[i]}, expected ${expected[i]} ± ${tol}`);
  }
}
const trs = (out, i = 0) => Array.from(out.subarray(i * 10, i * 10 + 10));

test('decomposeAffine: T(1,2,3)·Rz(90°)·S(2,3,4) gives that TRS', () => {
  // Rz(90°) maps x→y, y→−x; columns scaled by 2, 3, 4.
  const M = m44([0, 2, 0], [-3, 0, 0], [0, 0, 4], [1, 2, 3]);
  const out = new Float32Array(10);
  decomposeAffine(out, 0, M, 0);
  near(trs(out), [1, 2, 3, 0, 0, S, S, 2, 3, 4], 1e-6, 'trs');
});

test('decomposeAffine: a negative determinant negates the x scale (CONVENTIONS §2)', () => {
  const out = new Float32Array(10);
  decomposeAffine(out, 0, m44([-1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]), 0);
  near(trs(out), [0, 0, 0, 0, 0, 0, 1, -1, 1, 1], 1e-7, 'mirror x');
  // Mirror in y: det < 0, so sx = −1; dividing the x axis by it leaves diag(−1, −1, 1) = Rz(180°).
  decomposeAffine(out, 0, m44([1, 0, 0], [0, -1, 0], [0, 0, 1], [0, 0, 0]), 0);
  near(trs(out), [0, 0, 0, 0, 0, 1, 0, -1, 1, 1], 1e-7, 'mirror y');
});

test('decomposeAffine: every trace branch round-trips through posecast.js\'s own T·R·S (w ≥ 0)', () => {
  let seed = 7;
  const rand = () => { seed = (seed * 1103515245 + 12345) % 2147483648; return seed / 2147483648; };
  const L = new Float32Array(10), M = new Float32Array(16), out = new Float32Array(10);
  M[15] = 1;
  const cases = [[1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, 1], [S, 0, 0, S], [0, 0.6, 0.8, 0]];
  for (let k = 0; k < 200; k++) cases.push([rand() - 0.5, rand() - 0.5, rand() - 0.5, rand() - 0.5]);
  for (const q of cases) {
    const n = Math.hypot(...q), sign = q[3] < 0 ? -1 : 1;
    const r = q.map((v) => sign * v / n);
    L.set([rand() * 2 - 1, rand(), -rand(), ...r, 0.5 + rand(), 0.5 + rand(), 0.5 + rand()]);
    _internal.composeTRS(M, 0, null, 0, L, 0);
    decomposeAffine(out, 0, M, 0);
    assert.ok(out[6] >= 0, 'w ≥ 0');
    // q and −q are one rotation: compare up to sign when w = 0.
    const flip = r[3] === 0 && Math.sign(out[3] + out[4] + out[5]) !== Math.sign(r[0] + r[1] + r[2]) ? -1 : 1;
    near(trs(out), [L[0], L[1], L[2], ...r.map((v) => flip * v), L[7], L[8], L[9]], 2e-6, `q ${q}`);
  }
});

test('invertAffine: M·inverse(M) = I for a rotated, scaled, moved matrix; singular gives false', () => {
  const M = m44([0, 2, 0], [-3, 0, 0], [0, 0, 4], [1, 2, 3]);
  const inv = new Float32Array(16), prod = new Float32Array(16);
  assert.equal(invertAffine(inv, 0, M, 0), true);
  // Hand-derived: inverse = S⁻¹·Rz(−90°)·T(−1,−2,−3): x axis (0, −1/3, 0), y axis (1/2, 0, 0),
  // z axis (0, 0, 1/4), translation S⁻¹·Rz(−90°)·(−1, −2, −3) = S⁻¹·(−2, 1, −3) = (−1, 1/3, −3/4).
  near(Array.from(inv), [0, -1 / 3, 0, 0, 0.5, 0, 0, 0, 0, 0, 0.25, 0, -1, 1 / 3, -0.75, 1], 1e-6, 'inverse');
  mulAffine(prod, 0, M, 0, inv, 0);
  near(Array.from(prod), [1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1, 0, 0, 0, 0, 1], 1e-6, 'M·M⁻¹');
  assert.equal(invertAffine(inv, 0, m44([1, 0, 0], [2, 0, 0], [0, 0, 1], [0, 0, 0]), 0), false);
});

// ---------------------------------------------------------------------------------------
// PoseAdapter on the §9 example: every encoding and space gives the same locals and worlds.

const DOC = readFileSync(fileURLToPath(new URL('../../proto/PROTOCOL.md', import.meta.url)), 'utf8');
function example(name) {
  const m = new RegExp(`<!-- example: ${name} -->\\s*\\n\`\`\`hex\\n([\\s\\S]*?)\\n\`\`\``).exec(DOC);
  return Uint8Array.from(m[1].split('\n').flatMap((l) => l.slice(6).trim().split(' ').map((h) => parseInt(h, 16))));
}

// The prose pose, hand-derived (root identity): world(hip) = T(0,0.5,0)·Rz(90°);
// world(knee) = world(hip)·T(0,−0.5,0), translation (0,0.5,0) + Rz·(0,−0.5,0) = (0.5,0.5,0).
const RZ = [[0, 1, 0], [-1, 0, 0], [0, 0, 1]];
const WORLD_HIP = m44(...RZ, [0, 0.5, 0]);
const WORLD_KNEE = m44(...RZ, [0.5, 0.5, 0]);
const LOCALS = [[0, 0, 0, 0, 0, 0, 1, 1, 1, 1], [0, 0.5, 0, 0, 0, S, S, 1, 1, 1], [0, -0.5, 0, 0, 0, 0, 1, 1, 1, 1]];
const HEADER = { avatarId: 1, sequence: 41, tick: 1234, clip: 0, sampleTime: 0.5 };

function decoded(messages) {
  const d = new StreamDecoder();
  const sk = d.handleMessage(example('skeleton'));
  const adapter = new PoseAdapter(sk.skeleton);
  return messages.map((m) => {
    const r = d.handleMessage(m);
    assert.equal(r.kind, 'pose', JSON.stringify(r));
    return { locals: Array.from(adapter.locals(r)), world: Array.from(adapter.jointWorld(r)) };
  });
}

test('PoseAdapter: the §9 pose in every encoding and space gives the prose\'s locals and world matrices', () => {
  const localM = LOCALS.map((l) => { const m = new Float32Array(16); _internal.composeTRS(m, 0, null, 0, l, 0); return to43(m); });
  const frames = {
    pose_trs_q: example('pose_trs_q'),
    pose_trs_f32: example('pose_trs_f32'),
    pose_mat43_palette: example('pose_mat43_palette'),
    mat43_local: frame(MSG.POSE, poseMat43Body({ ...HEADER, space: 0 }, localM)),
    mat43_model: frame(MSG.POSE, poseMat43Body({ ...HEADER, space: 1 }, [to43(WORLD_HIP), to43(WORLD_KNEE)])),
  };
  const results = decoded(Object.values(frames));
  Object.keys(frames).forEach((name, k) => {
    // TRS_Q carries the stated quantisation error (§6): 1.5e-4 rad, 1.6e-5 m for [−1, 1], B = 16.
    const tol = name === 'pose_trs_q' ? 2e-4 : 1e-6;
    near(results[k].locals, LOCALS.flat(), tol, `${name} locals`);
    near(results[k].world, [...WORLD_HIP, ...WORLD_KNEE], tol, `${name} world`);
  });
});

test('PoseAdapter: a model frame under an animated helper keeps the world pose (the helper at rest)', () => {
  // The root helper is not in model frames (§5). Put the whole leg 2 m up: world(hip) and
  // world(knee) moved by (0, 2, 0). With the root at rest (identity), the hip's local takes it.
  const up = (m) => { const c = Float32Array.from(m); c[13] += 2; return to43(c); };
  const [r] = decoded([frame(MSG.POSE, poseMat43Body({ ...HEADER, space: 1 }, [up(WORLD_HIP), up(WORLD_KNEE)]))]);
  near(r.locals, [...LOCALS[0], 0, 2.5, 0, 0, 0, S, S, 1, 1, 1, ...LOCALS[2]], 1e-6, 'locals');
});

// ---------------------------------------------------------------------------------------
// Interpolation.

function angleBetween(q, p) { // 2·atan2(|vector part of q*·p|, |its w|): exact near 0
  const [x, y, z, w] = q, [a, b, c, d] = p;
  const rx = w * a - x * d - y * c + z * b, ry = w * b + x * c - y * d - z * a, rz = w * c - x * b + y * a - z * d;
  const rw = w * d + x * a + y * b + z * c;
  return 2 * Math.atan2(Math.hypot(rx, ry, rz), Math.abs(rw));
}

test('interpolateTRS: halfway from identity to Rz(90°) is Rz(45°); t and s lerp', () => {
  const A = Float32Array.from([0, 0, 0, 0, 0, 0, 1, 1, 1, 1]);
  const B = Float32Array.from([2, -4, 6, 0, 0, S, S, 3, 1, 1]);
  const out = new Float32Array(10);
  interpolateTRS(out, 0, A, 0, B, 0, 0.5);
  near(trs(out), [1, -2, 3, 0, 0, Math.sin(Math.PI / 8), Math.cos(Math.PI / 8), 2, 1, 1], 1e-6, 'halfway');
  interpolateTRS(out, 0, A, 0, B, 0, 0);
  near(trs(out), Array.from(A), 1e-7, 'u = 0');
  interpolateTRS(out, 0, A, 0, B, 0, 1);
  near(trs(out), Array.from(B), 1e-7, 'u = 1');
});

test('interpolateTRS: the shorter arc when the two quaternions are in opposite hemispheres', () => {
  // Rz(170°) and Rz(−170°) = −Rz(190°): 20° apart along the short way, through Rz(180°).
  const h = (deg) => (deg * Math.PI) / 360;
  const A = Float32Array.from([0, 0, 0, 0, 0, Math.sin(h(170)), Math.cos(h(170)), 1, 1, 1]);
  const B = Float32Array.from([0, 0, 0, 0, 0, Math.sin(h(-170)), Math.cos(h(-170)), 1, 1, 1]);
  const out = new Float32Array(10);
  interpolateTRS(out, 0, A, 0, B, 0, 0.5);
  assert.ok(angleBetween(Array.from(out.subarray(3, 7)), [0, 0, 1, 0]) < 1e-6, 'halfway is Rz(180°)');
  assert.ok(out[6] >= 0);
});

test('interpolateTRS: constant angular speed (slerp, not nlerp) over a 120° step', () => {
  const th = (120 * Math.PI) / 180;
  const A = Float32Array.from([0, 0, 0, 0, 0, 0, 1, 1, 1, 1]);
  const B = Float32Array.from([0, 0, 0, Math.sin(th / 2), 0, 0, Math.cos(th / 2), 1, 1, 1]);
  const out = new Float32Array(10);
  for (const u of [0.1, 0.25, 0.5, 0.8]) {
    interpolateTRS(out, 0, A, 0, B, 0, u);
    assert.ok(Math.abs(angleBetween([0, 0, 0, 1], Array.from(out.subarray(3, 7))) - u * th) < 1e-6, `u ${u}`);
  }
});

test('worldTRS: the world transform as a TRS entry (PROTOCOL.md §6), identity without one', () => {
  const out = new Float32Array(20);
  worldTRS(out, 10, { x: 1.5, y: 0, z: -2, yaw: Math.PI / 2 });
  // Ry(90°) = (0, sin 45°, 0, cos 45°): +Z turns to +X.
  const expect = [1.5, 0, -2, 0, Math.SQRT1_2, 0, Math.SQRT1_2, 1, 1, 1];
  for (let k = 0; k < 10; k++) assert.ok(Math.abs(out[10 + k] - expect[k]) < 1e-6, `entry ${k}: ${out[10 + k]} vs ${expect[k]}`);
  worldTRS(out, 0, null);
  assert.deepEqual([...out.subarray(0, 10)], [0, 0, 0, 0, 0, 0, 1, 1, 1, 1]);
  // Halfway between two frames a walker is halfway along (interpolateTRS lerps the translation).
  const a = new Float32Array(10), b = new Float32Array(10), mid = new Float32Array(10);
  worldTRS(a, 0, { x: 0, y: 0, z: 1.0, yaw: 0 });
  worldTRS(b, 0, { x: 0, y: 0, z: 1.04, yaw: 0 });
  interpolateTRS(mid, 0, a, 0, b, 0, 0.5);
  assert.ok(Math.abs(mid[2] - 1.02) < 1e-6);
});
