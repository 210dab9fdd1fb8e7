// node --test web/test/
// The browser protocol module against proto/PROTOCOL.md: its §9 hex examples, the values its
// prose states (hand-checked here, not read back from the bytes), and hostile input.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import {
  StreamDecoder, FrameReader, encodeHello, encodeControl, decodeHello, decodeBody, isError,
  ERROR_NAMES, MSG, MAX_BODY, POSE_FLAG_BLENDED, POSE_FLAG_ROOT_MOVED, POSE_FLAG_INTERPOLATED, poseLodRate, sequenceNewer, sequenceStep, _internal,
} from '../posecast.js';
import {
  frame, skeletonBody, poseMat43Body, poseTrsF32Body, poseTrsQBody, welcomeBody, toHalf, Writer,
} from '../bench/encoder.js';

// ---------------------------------------------------------------------------------------
// The document and its examples.

const DOC = readFileSync(fileURLToPath(new URL('../../proto/PROTOCOL.md', import.meta.url)), 'utf8');

function parseExamples(md) {
  const out = new Map();
  const re = /<!-- example: ([A-Za-z0-9_]+) -->\s*\n```hex\n([\s\S]*?)\n```/g;
  for (let m; (m = re.exec(md));) {
    const bytes = [];
    for (const line of m[2].split('\n')) {
      const lm = /^([0-9a-f]{4}):((?: [0-9a-f]{2})+)\s*$/.exec(line);
      assert.ok(lm, `example ${m[1]}: bad hex line ${JSON.stringify(line)}`);
      assert.equal(parseInt(lm[1], 16), bytes.length, `example ${m[1]}: offset column`);
      for (const h of lm[2].trim().split(' ')) bytes.push(parseInt(h, 16));
    }
    assert.ok(!out.has(m[1]), `example ${m[1]} twice`);
    out.set(m[1], Uint8Array.from(bytes));
  }
  return out;
}

// §12's UDP datagrams are not framed messages, and a browser has no UDP: they are
// left to the C++ doc test (tests/proto/protocol_doc_test.cpp).
const EX = new Map([...parseExamples(DOC)].filter(([name]) => !name.startsWith('udp_')));
const body = (msg) => msg.subarray(8);
const typeOf = (msg) => msg[4] | (msg[5] << 8);
const KNOWN_ERRORS = new Set([...ERROR_NAMES, 'unknown_avatar']);

/** A decoder that has seen the example SKELETON. */
function withSkeleton() {
  const d = new StreamDecoder();
  const r = d.handleMessage(EX.get('skeleton'));
  assert.equal(r.kind, 'skeleton');
  return d;
}

function near(actual, expected, tol, what) {
  assert.equal(actual.length, expected.length, `${what}: length`);
  for (let i = 0; i < expected.length; i++) {
    assert.ok(Math.abs(actual[i] - expected[i]) <= tol, `${what}[${i}] = ${actual[i]}, expected ${expected[i]} ± ${tol}`);
  }
}
const mat = (m, k) => Array.from(m.subarray(k * 16, k * 16 + 16));
/** Column-major 4x4 from 4x3 columns: x axis, y axis, z axis, translation. */
const m44 = (x, y, z, t) => [...x, 0, ...y, 0, ...z, 0, ...t, 1];

// The §9 pose in prose: the hip turned 90° about Z and moved to (0, 0.5, 0), the knee at rest.
// Hand-derived (root identity): world(hip) = T(0,0.5,0)·Rz(90°), Rz(90°) maps x→y, y→−x.
// world(knee) = world(hip)·T(0,−0.5,0): translation (0,0.5,0) + Rz(0,−0.5,0) = (0.5, 0.5, 0).
// palette(hip) = world(hip)·T(0,−1,0): (0,0.5,0) + Rz(0,−1,0) = (1, 0.5, 0).
// palette(knee) = world(knee)·T(0,−0.5,0): (0.5,0.5,0) + (0.5,0,0) = (1, 0.5, 0).
// NOTE: PROTOCOL.md §9 says joint 0's palette translation is (0, 1, 0); its own pose gives
// (1, 0.5, 0), and so do the bytes of pose_mat43_palette. The prose is wrong there.
const RZ_X = [0, 1, 0], RZ_Y = [-1, 0, 0], RZ_Z = [0, 0, 1];
const WORLD_HIP = m44(RZ_X, RZ_Y, RZ_Z, [0, 0.5, 0]);
const WORLD_KNEE = m44(RZ_X, RZ_Y, RZ_Z, [0.5, 0.5, 0]);
const PALETTE_BOTH = m44(RZ_X, RZ_Y, RZ_Z, [1, 0.5, 0]);
const S = Math.SQRT1_2;
const POSE_LOCALS = [
  { t: [0, 0, 0], r: [0, 0, 0, 1], s: [1, 1, 1] },
  { t: [0, 0.5, 0], r: [0, 0, S, S], s: [1, 1, 1] },
  { t: [0, -0.5, 0], r: [0, 0, 0, 1], s: [1, 1, 1] },
];
const POSE_HEADER = { avatarId: 1, sequence: 41, tick: 1234, clip: 0, sampleTime: 0.5 };

// The rotation bound of §6 for R bits: half a step e, |Δq| ≤ √12·e, angle ≤ 2|Δq|.
const rotBoundRad = (R) => 2 * Math.sqrt(12) * (Math.SQRT2 / (2 ** R - 1)) / 2;
const DEG = Math.PI / 180;
function angleBetween(q, p) {
  const d = Math.abs(q[0] * p[0] + q[1] * p[1] + q[2] * p[2] + q[3] * p[3]) /
    (Math.hypot(...q) * Math.hypot(...p));
  return 2 * Math.acos(Math.min(1, d));
}

// ---------------------------------------------------------------------------------------
// §9 worked examples.

test('PROTOCOL.md §9 has the eight examples, each one well-framed message', () => {
  assert.deepEqual([...EX.keys()].sort(), ['control_subscribe', 'hello', 'pose_mat43_palette', 'pose_root_moved', 'pose_trs_f32',
    'pose_trs_q', 'skeleton', 'welcome']);
  for (const [name, msg] of EX) {
    const len = msg[0] | (msg[1] << 8) | (msg[2] << 16) | (msg[3] << 24);
    assert.equal(len + 8, msg.length, `${name}: body_length`);
    assert.equal(msg[6] | msg[7], 0, `${name}: reserved`);
  }
});

test('hello: encodeHello("cli") is the example byte for byte, and decodes back', () => {
  assert.deepEqual(encodeHello('cli'), EX.get('hello'));
  const h = decodeHello(body(EX.get('hello')));
  assert.deepEqual(h, { kind: 'hello', versionMin: 1, versionMax: 1, clientName: 'cli' });
  // A client never receives HELLO: the stream decoder refuses it as a type.
  assert.equal(new StreamDecoder().handleMessage(EX.get('hello')).error, 'unknown_type');
});

test('welcome: version 1, 30 Hz, id 0x1122334455667788, clock 1,000,000 µs, tick 30, "srv"', () => {
  const w = new StreamDecoder().handleMessage(EX.get('welcome'));
  assert.deepEqual(w, { kind: 'welcome', version: 1, tickHz: 30, serverId: 0x1122334455667788n,
    serverTimeUs: 1000000, tick: 30, serverName: 'srv' });
});

test('control_subscribe: encodeControl gives the example bytes (60 bytes of text) and decodes back', () => {
  const obj = { type: 'subscribe', id: 1, avatars: '*', encoding: 'TRS_Q' };
  const msg = encodeControl(obj);
  assert.equal(msg.length - 8, 60);
  assert.deepEqual(msg, EX.get('control_subscribe'));
  assert.deepEqual(new StreamDecoder().handleMessage(msg), { kind: 'reply', json: obj });
});

test('skeleton: the two-joint leg as the prose describes it', () => {
  const r = new StreamDecoder().handleMessage(EX.get('skeleton'));
  assert.equal(r.kind, 'skeleton');
  assert.equal(r.avatarId, 1);
  const sk = r.skeleton;
  assert.equal(sk.avatarName, 'demo-1'); assert.equal(sk.source, 'demo.glb'); assert.equal(sk.skinName, 'leg');
  assert.deepEqual(sk.nodes.map((n) => [n.name, n.joint]), [['root', -1], ['hip', 0], ['knee', 1]]);
  // Parents are not stated in the prose; a leg hangs root → hip → knee, which the bytes say too.
  assert.deepEqual(sk.nodes.map((n) => n.parent), [-1, 0, 1]);
  assert.deepEqual(Array.from(sk.nodes[0].translation), [0, 0, 0]);
  assert.deepEqual(Array.from(sk.nodes[1].translation), [0, 1, 0]);
  assert.deepEqual(Array.from(sk.nodes[2].translation), [0, -0.5, 0]);
  for (const n of sk.nodes) {
    assert.deepEqual(Array.from(n.rotation), [0, 0, 0, 1]);
    assert.deepEqual(Array.from(n.scale), [1, 1, 1]);
  }
  assert.deepEqual(sk.joints.map((j) => j.node), [1, 2]);
  assert.deepEqual(Array.from(sk.joints[0].inverseBind), [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, -1, 0]); // T(0,−1,0)
  assert.deepEqual(Array.from(sk.joints[1].inverseBind), [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, -0.5, 0]); // T(0,−0.5,0)
  assert.deepEqual(sk.clips, [{ index: 0, name: 'walk', duration: 1 }]);
  assert.equal(sk.rotationBits, 15); assert.equal(sk.translationBits, 16);
  assert.deepEqual(Array.from(sk.translationMin), [-1, -1, -1]);
  assert.deepEqual(Array.from(sk.translationMax), [1, 1, 1]);
  // The prose's skeleton, put through the test encoder, is the example byte for byte.
  assert.deepEqual(frame(MSG.SKELETON, skeletonBody(sk)), EX.get('skeleton'));
});

function checkPoseHeader(h, encoding, space, count) {
  assert.deepEqual({ ...h }, { avatarId: 1, sequence: 41, tick: 1234, clip: 0, encoding, space, sampleTime: 0.5, count, flags: 0, world: null });
}

test('pose_mat43_palette: header and both palette matrices as derived from the prose pose', () => {
  const d = withSkeleton();
  const r = d.handleMessage(EX.get('pose_mat43_palette'));
  assert.equal(r.kind, 'pose');
  checkPoseHeader(r.header, 1, 2, 2);
  assert.equal(r.world, null); assert.equal(r.jointWorld, null); assert.equal(r.locals, null);
  // x axis (≈0, 1, 0), y axis (−1, ≈0, 0), z axis (0, 0, 1) as the prose says; translation
  // (1, 0.5, 0) as derived above (the prose's "(0, 1, 0)" is wrong).
  near(mat(r.palette, 0), PALETTE_BOTH, 1e-6, 'palette[0]');
  near(mat(r.palette, 1), PALETTE_BOTH, 1e-6, 'palette[1]');
});

test('pose_trs_f32: node 1 at (0, 0.5, 0) turned 90° about z; model space and palette rebuilt (§10)', () => {
  const d = withSkeleton();
  const r = d.handleMessage(EX.get('pose_trs_f32'));
  checkPoseHeader(r.header, 2, 0, 3);
  const L = r.locals;
  assert.deepEqual(Array.from(L.subarray(0, 10)), [0, 0, 0, 0, 0, 0, 1, 1, 1, 1]);
  assert.deepEqual(Array.from(L.subarray(10, 13)), [0, 0.5, 0]);
  assert.equal(L[15], Math.fround(0.70710677)); // f3 04 35 3f
  assert.equal(L[16], Math.fround(0.70710677));
  assert.deepEqual(Array.from(L.subarray(20, 30)), [0, -0.5, 0, 0, 0, 0, 1, 1, 1, 1]);
  near(mat(r.world, 0), m44([1, 0, 0], [0, 1, 0], [0, 0, 1], [0, 0, 0]), 1e-6, 'world[root]');
  near(mat(r.world, 1), WORLD_HIP, 1e-6, 'world[hip]');
  near(mat(r.world, 2), WORLD_KNEE, 1e-6, 'world[knee]');
  near(mat(r.jointWorld, 0), WORLD_HIP, 1e-6, 'jointWorld[0]');
  near(mat(r.palette, 0), PALETTE_BOTH, 1e-6, 'palette[0]');
  near(mat(r.palette, 1), PALETTE_BOTH, 1e-6, 'palette[1]');
  // Same palette as the MAT43_F32 example's bytes.
  const p = d.handleMessage(EX.get('pose_mat43_palette'));
  near(Array.from(p.palette), Array.from(r.palette), 1e-6, 'palette vs pose_mat43_palette');
});

test('pose_trs_q: 3 entries in 25 payload bytes, first byte 0c, values within the §6 bounds', () => {
  const msg = EX.get('pose_trs_q');
  assert.equal(msg.length - 8 - 28, 25);
  assert.equal(msg[8 + 28], 0x0c);
  const d = withSkeleton();
  const r = d.handleMessage(msg);
  checkPoseHeader(r.header, 3, 0, 3);
  const L = r.locals, rb = rotBoundRad(15), tb = 2 / 65535 / 2;
  const q = (i) => Array.from(L.subarray(i * 10 + 3, i * 10 + 7));
  assert.ok(angleBetween(q(0), [0, 0, 0, 1]) <= rb);
  assert.ok(angleBetween(q(1), [0, 0, S, S]) <= rb);
  assert.ok(angleBetween(q(2), [0, 0, 0, 1]) <= rb);
  assert.ok(rb <= 0.009 * DEG);
  // Node 0 and 2 at rest: translation exactly the rest one; node 1 within half a step.
  assert.deepEqual(Array.from(L.subarray(0, 3)), [0, 0, 0]);
  assert.deepEqual(Array.from(L.subarray(20, 23)), [0, -0.5, 0]);
  near(Array.from(L.subarray(10, 13)), [0, 0.5, 0], tb * 1.0001, 'node 1 translation');
  for (let i = 0; i < 3; i++) assert.deepEqual(Array.from(L.subarray(i * 10 + 7, i * 10 + 10)), [1, 1, 1]);
  // The prose's k values: the test encoder, fed the prose pose, reproduces the bytes.
  const sk = d.skeleton(1);
  assert.deepEqual(frame(MSG.POSE, poseTrsQBody(POSE_HEADER, sk, POSE_LOCALS)), msg);
  // Its palette agrees with the exact one within the quantisation error.
  near(mat(r.palette, 0), PALETTE_BOTH, 5e-4, 'palette[0]');
  near(mat(r.palette, 1), PALETTE_BOTH, 5e-4, 'palette[1]');
});

test('the test encoder reproduces pose_trs_f32 from the prose values', () => {
  const sk = withSkeleton().skeleton(1);
  assert.deepEqual(frame(MSG.POSE, poseTrsF32Body(POSE_HEADER, POSE_LOCALS.map((e) => ({ ...e, r: e.r.map(Math.fround) })))),
    EX.get('pose_trs_f32'));
  assert.equal(sk.joints.length, 2);
});

// ---------------------------------------------------------------------------------------
// Hostile input.

test('every example truncated at every byte offset is a named error, never an exception', () => {
  for (const [name, msg] of EX) {
    const type = typeOf(msg);
    for (let n = 0; n < msg.length; n++) {
      const d = withSkeleton();
      const cut = msg.slice(0, n);
      // Whole message cut short (a WebSocket message must be a whole protocol message).
      assert.equal(d.handleMessage(cut).error, 'truncated', `${name} cut at ${n}`);
      // The stream splitter just waits for more.
      const fr = new FrameReader(); fr.push(cut);
      assert.equal(fr.next(), null, `${name} cut at ${n}: FrameReader`);
      if (n < 8) continue;
      // The body cut short under a header that agrees with it.
      const r = type === MSG.HELLO ? decodeHello(cut, 8) : d.handle(type, cut, 8);
      const expected = type === MSG.CONTROL ? ['bad_json', 'bad_string'] : ['truncated'];
      assert.ok(isError(r) && expected.includes(r.error), `${name} body cut at ${n - 8}: ${JSON.stringify(r)}`);
    }
  }
});

test('a byte after the fields is trailing_bytes', () => {
  for (const [name, msg] of EX) {
    const type = typeOf(msg);
    if (type === MSG.CONTROL) continue; // JSON text: an extra byte is bad_json, not trailing_bytes
    const longer = new Uint8Array(msg.length + 1); longer.set(msg);
    const d = withSkeleton();
    assert.equal(d.handleMessage(longer).error, 'trailing_bytes', `${name}: message longer than body_length`);
    const b2 = longer.subarray(8);
    const r = type === MSG.HELLO ? decodeHello(b2) : d.handle(type, b2);
    assert.equal(r.error, 'trailing_bytes', name);
  }
});

function header(len, type, reserved = 0) {
  return Uint8Array.from([len & 255, (len >>> 8) & 255, (len >>> 16) & 255, len >>> 24, type & 255, type >>> 8, reserved & 255, reserved >>> 8]);
}

test('framing: too_large before the body, unknown types, bad reserved, sticky errors', () => {
  let fr = new FrameReader();
  fr.push(header(MAX_BODY + 1, MSG.POSE));
  assert.equal(fr.next().error, 'too_large');
  fr.push(EX.get('welcome'));
  assert.equal(fr.next().error, 'too_large', 'sticky');
  fr = new FrameReader(); fr.push(header(MAX_BODY, MSG.CONTROL));
  assert.equal(fr.next(), null, 'exactly 1 MiB is allowed: wait for the body');
  for (const t of [0, 6, 7, 0xffff]) {
    fr = new FrameReader(); fr.push(header(0, t));
    assert.equal(fr.next().error, 'unknown_type', `type ${t}`);
    assert.equal(new StreamDecoder().handleMessage(header(0, t)).error, 'unknown_type');
    assert.equal(new StreamDecoder().handle(t, new Uint8Array(0)).error, 'unknown_type');
  }
  for (const res of [1, 0x100, 0xffff]) {
    const m = EX.get('welcome').slice(); m[6] = res & 255; m[7] = res >>> 8;
    assert.equal(new StreamDecoder().handleMessage(m).error, 'bad_reserved');
    fr = new FrameReader(); fr.push(m); assert.equal(fr.next().error, 'bad_reserved');
  }
  const big = new Uint8Array(8 + MAX_BODY + 1); big.set(header(MAX_BODY + 1, MSG.CONTROL));
  assert.equal(new StreamDecoder().handleMessage(big).error, 'too_large');
  assert.equal(new StreamDecoder().handle(MSG.CONTROL, big, 8).error, 'too_large');
});

test('FrameReader splits a stream cut into arbitrary chunks, in order', () => {
  const all = [...EX.values()];
  const stream = new Uint8Array(all.reduce((n, m) => n + m.length, 0) * 3);
  let o = 0; for (let rep = 0; rep < 3; rep++) for (const m of all) { stream.set(m, o); o += m.length; }
  let seed = 7;
  const rnd = () => (seed = (seed * 1103515245 + 12345) >>> 0) / 2 ** 32;
  for (let trial = 0; trial < 50; trial++) {
    const fr = new FrameReader(), d = new StreamDecoder(), kinds = [];
    for (let p = 0; p < stream.length;) {
      const n = 1 + Math.floor(rnd() * (trial % 2 ? 5 : 200));
      fr.push(stream.subarray(p, p + n)); p += n;
      for (let f; (f = fr.next()) !== null;) {
        assert.ok(!isError(f), JSON.stringify(f));
        const r = d.handleFrame(f);
        kinds.push(r.kind ?? r.error);
      }
    }
    assert.equal(fr.pending, 0);
    const one = ['unknown_type', 'welcome', 'reply', 'skeleton', 'pose', 'pose', 'pose', 'pose'];
    assert.deepEqual(kinds, [...one, ...one, ...one]);
  }
});

// Pose bodies with one field changed: offsets from §6's table.
function poseWith(name, edit) {
  const m = EX.get(name).slice(); edit(m.subarray(8), new DataView(m.buffer, 8)); return m;
}

test('POSE: unknown avatar, count, encoding, space, reserved, non-finite', () => {
  const fresh = new StreamDecoder();
  assert.equal(fresh.handleMessage(EX.get('pose_trs_q')).error, 'unknown_avatar');
  const d = withSkeleton();
  const err = (m) => d.handleMessage(m).error;
  assert.equal(err(poseWith('pose_trs_q', (b, v) => v.setUint32(0, 2, true))), 'unknown_avatar');
  for (const c of [0, 2, 4, 1024, 65535]) assert.equal(err(poseWith('pose_trs_f32', (b, v) => v.setUint16(24, c, true))), 'bad_count', `count ${c}`);
  assert.equal(err(poseWith('pose_mat43_palette', (b, v) => v.setUint16(24, 3, true))), 'bad_count');
  for (const e of [0, 4, 5, 255]) assert.equal(err(poseWith('pose_trs_f32', (b) => { b[18] = e; })), 'unsupported_encoding', `encoding ${e}`);
  for (const s of [3, 255]) assert.equal(err(poseWith('pose_mat43_palette', (b) => { b[19] = s; })), 'out_of_range', `space ${s}`);
  for (const s of [1, 2]) {
    assert.equal(err(poseWith('pose_trs_f32', (b) => { b[19] = s; })), 'unsupported_encoding', `TRS_F32 space ${s}`);
    assert.equal(err(poseWith('pose_trs_q', (b) => { b[19] = s; })), 'unsupported_encoding', `TRS_Q space ${s}`);
  }
  // Flags: bit 0 (blended) decodes and is reported; bit 1 (root moved) adds a block; any other bit is reserved.
  const blended = d.handleMessage(poseWith('pose_trs_q', (b, v) => v.setUint16(26, 1, true)));
  assert.equal(blended.kind, 'pose');
  assert.equal(blended.header.flags, POSE_FLAG_BLENDED);
  assert.equal(blended.header.world, null);
  // Bits 2-3: the update rate (lod 0..2); lod 3 is reserved.
  for (const [f, rate] of [[4, 2], [8, 4], [9, 4]]) {
    const lod = d.handleMessage(poseWith('pose_trs_q', (b, v) => v.setUint16(26, f, true)));
    assert.equal(lod.kind, 'pose', `flags ${f}`);
    assert.equal(poseLodRate(lod.header.flags), rate);
  }
  // Bit 4: interpolated (a fill frame between two exact ones, §6), here at lod 2.
  const fill = d.handleMessage(poseWith('pose_trs_q', (b, v) => v.setUint16(26, 16 | 8, true)));
  assert.equal(fill.kind, 'pose');
  assert.equal(fill.header.flags & POSE_FLAG_INTERPOLATED, POSE_FLAG_INTERPOLATED);
  for (const f of [12, 13, 32, 0x8000]) assert.equal(err(poseWith('pose_trs_q', (b, v) => v.setUint16(26, f, true))), 'bad_reserved', `flags ${f}`);
  for (const t of [NaN, Infinity, -Infinity]) assert.equal(err(poseWith('pose_trs_q', (b, v) => v.setFloat32(20, t, true))), 'non_finite');
  assert.equal(err(poseWith('pose_mat43_palette', (b, v) => v.setFloat32(28 + 4 * 7, NaN, true))), 'non_finite');
  assert.equal(err(poseWith('pose_trs_f32', (b, v) => v.setFloat32(28 + 40 + 4, Infinity, true))), 'non_finite');
  assert.equal(err(poseWith('pose_trs_f32', (b, v) => v.setFloat32(28 + 40 + 12, 0.5, true))), 'out_of_range', 'non-unit rotation');
  // The decoder still works after all of that.
  assert.equal(d.handleMessage(EX.get('pose_trs_q')).kind, 'pose');
  // MAT43_F32 local and model spaces from a 3-node / 2-joint body.
  const sk = d.skeleton(1);
  const I = [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, 0, 0];
  const local = d.handleMessage(frame(MSG.POSE, poseMat43Body({ ...POSE_HEADER, space: 0 }, [I, [0, 1, 0, -1, 0, 0, 0, 0, 1, 0, 0.5, 0], [...I.slice(0, 9), 0, -0.5, 0]])));
  near(mat(local.world, 2), WORLD_KNEE, 1e-6, 'MAT43 local → world');
  near(mat(local.palette, 1), PALETTE_BOTH, 1e-6, 'MAT43 local → palette');
  const model = d.handleMessage(frame(MSG.POSE, poseMat43Body({ ...POSE_HEADER, space: 1 }, [
    [0, 1, 0, -1, 0, 0, 0, 0, 1, 0, 0.5, 0], [0, 1, 0, -1, 0, 0, 0, 0, 1, 0.5, 0.5, 0]])));
  assert.equal(model.world, null);
  near(mat(model.jointWorld, 1), WORLD_KNEE, 1e-6, 'MAT43 model');
  near(mat(model.palette, 0), PALETTE_BOTH, 1e-6, 'MAT43 model → palette');
  assert.equal(sk.nodes.length, 3);
});

test('TRS_Q: half-float scale infinity/NaN is non_finite; payload one byte short/long', () => {
  const d = withSkeleton();
  const sk = d.skeleton(1);
  for (const bad of [0x7c00, 0xfc00, 0x7e00, 0x7c01]) {
    const m = frame(MSG.POSE, poseTrsQBody(POSE_HEADER, sk, POSE_LOCALS, { forceScale: true, scaleBits: [0x3c00, bad, 0x3c00] }));
    assert.equal(d.handleMessage(m).error, 'non_finite', `half ${bad.toString(16)}`);
  }
  const ok = frame(MSG.POSE, poseTrsQBody(POSE_HEADER, sk, POSE_LOCALS, { forceScale: true, scaleBits: [0x3c00, 0xc000, 0x7bff] }));
  const r = d.handleMessage(ok);
  assert.deepEqual(Array.from(r.locals.subarray(7, 10)), [1, -2, 65504]);
  const b = ok.subarray(8);
  assert.equal(d.handle(MSG.POSE, b.subarray(0, b.length - 1)).error, 'truncated');
  const longer = new Uint8Array(b.length + 1); longer.set(b);
  assert.equal(d.handle(MSG.POSE, longer).error, 'trailing_bytes');
});

function skeletonFrom() { return new StreamDecoder().handleMessage(EX.get('skeleton')).skeleton; }
const clone = (sk) => structuredClone(sk);

test('SKELETON: counts, bit widths, bounds, parents, joint links, floats, strings', () => {
  const base = skeletonFrom();
  const err = (sk, counts) => new StreamDecoder().handle(MSG.SKELETON, skeletonBody(sk, counts)).error;
  assert.equal(err(base), undefined);
  // Counts are judged before their entries are read: no entries follow a bad count here.
  const head = new Writer().u32(1).str8('a').str8('b').str8('c');
  for (const n of [0, 1025, 65535]) {
    assert.equal(new StreamDecoder().handle(MSG.SKELETON, Uint8Array.from([...head.done(), n & 255, n >>> 8])).error, 'bad_count', `node_count ${n}`);
  }
  for (const j of [0, 4, 65535]) assert.equal(err(base, { jointCount: j }), 'bad_count', `joint_count ${j}`);
  for (const c of [1025, 65535]) assert.equal(err(base, { clipCount: c }), 'bad_count', `clip_count ${c}`);
  for (const [rb, tb] of [[7, 16], [21, 16], [15, 7], [15, 25], [0, 0]]) {
    assert.equal(err({ ...clone(base), rotationBits: rb, translationBits: tb }), 'out_of_range', `bits ${rb}/${tb}`);
  }
  for (const [rb, tb] of [[8, 8], [20, 24]]) assert.equal(err({ ...clone(base), rotationBits: rb, translationBits: tb }), undefined);
  let s = clone(base); s.translationMin[1] = 2; assert.equal(err(s), 'out_of_range', 'min > max');
  s = clone(base); s.translationMin = [1, 1, 1]; assert.equal(err(s), undefined, 'min = max is allowed');
  s = clone(base); s.nodes[1].parent = 1; assert.equal(err(s), 'out_of_range', 'parent = own index');
  s = clone(base); s.nodes[1].parent = 2; assert.equal(err(s), 'out_of_range', 'parent after the node');
  s = clone(base); s.nodes[1].parent = -2; assert.equal(err(s), 'out_of_range', 'parent −2');
  s = clone(base); s.nodes[0].gltfNode = -1; assert.equal(err(s), 'out_of_range', 'gltf_node −1');
  s = clone(base); s.joints[0].node = 2; assert.equal(err(s), 'out_of_range', 'joint → node of another joint');
  s = clone(base); s.joints[0].node = 3; assert.equal(err(s), 'out_of_range', 'joint → no such node');
  s = clone(base); s.nodes[0].joint = 0; assert.equal(err(s), 'out_of_range', 'two nodes claim joint 0');
  s = clone(base); s.nodes[2].joint = 5; assert.equal(err(s), 'out_of_range', 'node joint ≥ joint_count');
  s = clone(base); s.nodes[1].rotation = [0, 0, 0, 0.9]; assert.equal(err(s), 'out_of_range', 'rest rotation not unit');
  s = clone(base); s.nodes[1].rotation = [0, 0, 0, 1.0009]; assert.equal(err(s), undefined, 'unit within 1e-3');
  s = clone(base); s.clips[0].duration = -1; assert.equal(err(s), 'out_of_range', 'negative duration');
  for (const bad of [NaN, Infinity]) {
    s = clone(base); s.nodes[2].scale[1] = bad; assert.equal(err(s), 'non_finite');
    s = clone(base); s.joints[1].inverseBind[10] = bad; assert.equal(err(s), 'non_finite');
    s = clone(base); s.translationMax[2] = bad; assert.equal(err(s), 'non_finite');
    s = clone(base); s.clips[0].duration = bad; assert.equal(err(s), 'non_finite');
  }
  // Invalid UTF-8 in a str8.
  const m = EX.get('skeleton').slice();
  m[8 + 4 + 1] = 0xff; // first byte of "demo-1"
  assert.equal(new StreamDecoder().handleMessage(m).error, 'bad_string');
  // A failed SKELETON leaves the avatar's previous one in place.
  const d = withSkeleton();
  assert.equal(d.handleMessage(m).error, 'bad_string');
  assert.equal(d.handleMessage(EX.get('pose_trs_q')).kind, 'pose');
});

test('WELCOME and CONTROL replies: bad magic, version, tick rate, JSON, UTF-8', () => {
  const w = (o) => new StreamDecoder().handle(MSG.WELCOME, welcomeBody(o));
  assert.equal(w({ tickHz: 24, serverName: 'x' }).kind, 'welcome');
  assert.equal(w({ version: 2 }).error, 'unsupported_version');
  assert.equal(w({ version: 0 }).error, 'unsupported_version');
  assert.equal(w({ tickHz: 23 }).error, 'out_of_range');
  assert.equal(w({ tickHz: 241 }).error, 'out_of_range');
  assert.equal(w({ serverId: 0xffffffffffffffffn }).serverId, 0xffffffffffffffffn);
  const m = EX.get('welcome').slice(); m[8] = 0x51;
  assert.equal(new StreamDecoder().handleMessage(m).error, 'bad_magic');
  const c = (text) => new StreamDecoder().handle(MSG.CONTROL, typeof text === 'string' ? new TextEncoder().encode(text) : text);
  assert.deepEqual(c('{"type":"ok","id":3}'), { kind: 'reply', json: { type: 'ok', id: 3 } });
  assert.equal(c('{"type":"error","code":"bad_field"}').json.code, 'bad_field');
  for (const bad of ['', '[]', '1', 'null', '"x"', '{"type":', '{}x']) assert.equal(c(bad).error, 'bad_json', JSON.stringify(bad));
  assert.equal(c(Uint8Array.from([0x7b, 0xff, 0x7d])).error, 'bad_string');
  // Replies up to 1 MiB are accepted (§2), beyond the 64 KiB a client may send.
  const big = '{"type":"avatars","pad":"' + 'x'.repeat(200000) + '"}';
  assert.equal(c(big).kind, 'reply');
});

test('encodeHello and encodeControl: limits are error values', () => {
  assert.equal(encodeControl([1]).error, 'bad_json');
  assert.equal(encodeControl('x').error, 'bad_json');
  assert.equal(encodeControl(null).error, 'bad_json');
  assert.equal(encodeControl({ n: 1n }).error, 'bad_json');
  const cyc = {}; cyc.self = cyc;
  assert.equal(encodeControl(cyc).error, 'bad_json');
  assert.equal(encodeControl({ pad: 'x'.repeat(65536) }).error, 'too_large');
  assert.equal(encodeControl({ pad: 'x'.repeat(65536 - 10) }).length, 8 + 65536);
  assert.equal(encodeHello('x', { versionMin: 2, versionMax: 1 }).error, 'out_of_range');
  const h = encodeHello('é'.repeat(200)); // 400 bytes of UTF-8: cut to 254, never mid-character
  assert.equal(h[16], 254);
  assert.equal(decodeHello(h, 8).clientName, 'é'.repeat(127));
  const h2 = encodeHello('cli', { versionMin: 1, versionMax: 3 });
  assert.deepEqual(decodeHello(h2, 8), { kind: 'hello', versionMin: 1, versionMax: 3, clientName: 'cli' });
});

// ---------------------------------------------------------------------------------------
// Quantisation.

let seed = 12345;
const rnd = () => (seed = (Math.imul(seed, 1664525) + 1013904223) >>> 0) / 2 ** 32;
function randomQuat() {
  let q;
  do { q = [rnd() * 2 - 1, rnd() * 2 - 1, rnd() * 2 - 1, rnd() * 2 - 1]; } while (Math.hypot(...q) < 0.1 || Math.hypot(...q) > 1);
  const n = Math.hypot(...q); return q.map((x) => x / n);
}

/** A chain skeleton of n joints, no helpers, with the given bits and bounds. */
function chainSkeleton(n, R, B, lo = [-2, -1, -3], hi = [2, 3, 1]) {
  const nodes = [], joints = [];
  for (let i = 0; i < n; i++) {
    nodes.push({ parent: i - 1, gltfNode: i, joint: i, name: `j${i}`, translation: [0, 0.1, 0], rotation: [0, 0, 0, 1], scale: [1, 1, 1] });
    joints.push({ node: i, inverseBind: [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, -0.1 * (i + 1), 0] });
  }
  return { avatarId: 9, avatarName: 'chain', source: 'chain.glb', skinName: 's', nodes, joints, clips: [],
    rotationBits: R, translationBits: B, translationMin: lo, translationMax: hi };
}

/** Decoded rotations of `quats`, sent in frames of at most 1,024 nodes. */
function decodeRotations(R, quats) {
  const out = new Float32Array(quats.length * 10);
  for (let i = 0; i < quats.length; i += 1000) out.set(decodeRotationFrame(R, quats.slice(i, i + 1000)), i * 10);
  return out;
}

function decodeRotationFrame(R, quats) {
  const sk = chainSkeleton(quats.length, R, 16);
  const d = new StreamDecoder({ rebuild: false });
  d.handle(MSG.SKELETON, skeletonBody(sk));
  const r = d.handle(MSG.POSE, poseTrsQBody({ avatarId: 9 }, sk, quats.map((q) => ({ t: [0, 0.1, 0], r: q, s: [1, 1, 1] }))));
  assert.equal(r.kind, 'pose', JSON.stringify(r));
  return r.locals;
}

test('TRS_Q rotations: unit, w ≥ 0, within 0.009° at R = 15 (random, ties, w ≈ 0, near identity)', () => {
  const h = Math.SQRT1_2;
  const special = [
    [0, 0, 0, 1], [1, 0, 0, 0], [0, 1, 0, 0], [0, 0, 1, 0], [0, 0, 0, -1],
    [h, h, 0, 0], [0, h, 0, h], [h, 0, 0, -h], [0, 0, h, h], [-h, 0, h, 0],
    [0.5, 0.5, 0.5, 0.5], [-0.5, 0.5, -0.5, 0.5], [0.5, -0.5, 0.5, -0.5],
    [0.6, 0.8, 0, 1e-7], [0.6, 0, -0.8, -1e-7], [1e-6, -1e-6, 2e-6, 1], [0, 0, 1e-4, -1],
  ];
  const quats = [...special];
  for (let i = 0; i < 10000; i++) quats.push(randomQuat());
  const L = decodeRotations(15, quats);
  let worst = 0;
  quats.forEach((q, i) => {
    const p = Array.from(L.subarray(i * 10 + 3, i * 10 + 7));
    assert.ok(Math.abs(Math.hypot(...p) - 1) < 1e-6, `entry ${i} not unit`);
    assert.ok(p[3] >= 0, `entry ${i} w < 0`);
    worst = Math.max(worst, angleBetween(p, q));
  });
  assert.ok(worst <= 0.009 * DEG, `worst ${worst / DEG}°`);
  assert.ok(worst <= rotBoundRad(15), `worst ${worst} over the analytic ${rotBoundRad(15)}`);
});

test('TRS_Q rotations at other bit widths stay within the same analytic bound (2·√12·e)', () => {
  for (const R of [8, 10, 12, 20]) {
    const quats = []; for (let i = 0; i < 3000; i++) quats.push(randomQuat());
    const L = decodeRotations(R, quats);
    quats.forEach((q, i) => {
      const a = angleBetween(Array.from(L.subarray(i * 10 + 3, i * 10 + 7)), q);
      assert.ok(a <= rotBoundRad(R) * 1.05, `R=${R} entry ${i}: ${a} > ${rotBoundRad(R)}`);
    });
  }
});

test('TRS_Q translations within half a step, rest exact, degenerate axis = lo; scales within 2^-11', () => {
  for (const B of [8, 16, 24]) {
    const lo = [-2, -1, 0.25], hi = [2, 3, 0.25];
    const n = 200, sk = chainSkeleton(n, 15, B, lo, hi);
    const entries = [];
    for (let i = 0; i < n; i++) {
      const rest = i % 5 === 0;
      entries.push({ t: rest ? [0, 0.1, 0] : [lo[0] + rnd() * 4, lo[1] + rnd() * 4, 0.25], r: randomQuat(),
        s: i % 3 ? [0.01 + rnd() * 3, 0.5 + rnd(), 1] : [1, 1, 1] });
    }
    const d = new StreamDecoder();
    d.handle(MSG.SKELETON, skeletonBody(sk));
    const r = d.handle(MSG.POSE, poseTrsQBody({ avatarId: 9 }, sk, entries));
    assert.equal(r.kind, 'pose', JSON.stringify(r));
    const step = [4, 4, 0].map((w) => w / (2 ** B - 1));
    entries.forEach((e, i) => {
      const t = r.locals.subarray(i * 10, i * 10 + 3), s = r.locals.subarray(i * 10 + 7, i * 10 + 10);
      if (i % 5 === 0) assert.deepEqual(Array.from(t), [0, Math.fround(0.1), 0], 'rest translation exact');
      else for (let a = 0; a < 3; a++) assert.ok(Math.abs(t[a] - e.t[a]) <= step[a] / 2 * 1.0001 + 2e-7 * Math.abs(e.t[a]), `B=${B} axis ${a}`);
      assert.equal(t[2], i % 5 === 0 ? 0 : 0.25, 'hi = lo gives lo');
      for (let a = 0; a < 3; a++) assert.ok(Math.abs(s[a] - e.s[a]) <= Math.abs(e.s[a]) * 2 ** -11, `scale ${i}.${a}`);
    });
  }
});

test('binary16: every finite pattern decodes and re-encodes to itself; known values', () => {
  const { halfToNumber } = _internal;
  for (let h = 0; h < 65536; h++) {
    const v = halfToNumber(h);
    if (((h >>> 10) & 31) === 31) { assert.ok(Number.isNaN(v)); continue; }
    assert.equal(toHalf(v), h, `pattern ${h.toString(16)}`);
  }
  assert.equal(halfToNumber(0x3c00), 1); assert.equal(halfToNumber(0x0001), 2 ** -24);
  assert.equal(halfToNumber(0x7bff), 65504); assert.equal(halfToNumber(0x3555), 0.333251953125);
});

// ---------------------------------------------------------------------------------------
// Robustness and the allocation contract.

test('random corruption of every example never throws and only yields documented names', () => {
  let s2 = 99;
  const r8 = () => (s2 = (Math.imul(s2, 1103515245) + 12345) >>> 0) >>> 24;
  for (const [, msg] of EX) {
    for (let trial = 0; trial < 1500; trial++) {
      const m = msg.slice();
      const flips = 1 + (r8() & 3);
      for (let k = 0; k < flips; k++) m[(r8() * 256 + r8()) % m.length] = r8();
      const d = withSkeleton();
      let r;
      assert.doesNotThrow(() => { r = d.handleMessage(m); });
      if (isError(r)) assert.ok(KNOWN_ERRORS.has(r.error), r.error);
      else assert.ok(['welcome', 'reply', 'skeleton', 'pose'].includes(r.kind));
      const fr = new FrameReader(); fr.push(m);
      assert.doesNotThrow(() => { const f = fr.next(); if (f && !isError(f)) d.handleFrame(f); });
    }
  }
  for (let trial = 0; trial < 3000; trial++) {
    const n = r8() % 80, m = new Uint8Array(n);
    for (let i = 0; i < n; i++) m[i] = r8();
    const d = withSkeleton();
    for (const t of [1, 2, 3, 4, 5]) { const r = d.handle(t, m); assert.ok(!isError(r) || KNOWN_ERRORS.has(r.error)); }
  }
});

test('a POSE reuses its avatar\'s result object and typed arrays', () => {
  const d = withSkeleton();
  const a = d.handleMessage(EX.get('pose_trs_q'));
  const { locals, world, palette } = a;
  assert.ok(locals instanceof Float32Array && world instanceof Float32Array && palette instanceof Float32Array);
  const b = d.handleMessage(EX.get('pose_trs_f32'));
  assert.equal(b, a); assert.equal(b.locals, locals); assert.equal(b.world, world); assert.equal(b.palette, palette);
  assert.equal(palette.length, 2 * 16); assert.equal(world.length, 3 * 16); assert.equal(locals.length, 3 * 10);
});

test('sequence comparison wraps (§6)', () => {
  assert.ok(sequenceNewer(1, 0)); assert.ok(sequenceNewer(0, 0xffffffff)); assert.ok(!sequenceNewer(0, 1));
  assert.ok(!sequenceNewer(5, 5)); assert.ok(!sequenceNewer(0x80000000, 0));
  assert.equal(sequenceStep(2, 0xfffffffe), 4);
});

test('handleMessage takes an ArrayBuffer (WebSocket binaryType "arraybuffer") or any view', () => {
  const d = withSkeleton();
  const m = EX.get('pose_trs_q');
  const ab = m.buffer.slice(m.byteOffset, m.byteOffset + m.length);
  assert.equal(d.handleMessage(ab).kind, 'pose');
  assert.equal(d.handleMessage(new DataView(ab)).kind, 'pose');
  assert.equal(d.handle(MSG.POSE, ab.slice(8)).kind, 'pose');
  assert.equal(d.handleMessage('not bytes').error, 'internal');
  assert.equal(d.handle(MSG.POSE, m, 8, m.length).error, 'internal', 'a range past the end of the buffer');
});

// §6 / §9 root moved: the world block after the header, hand-checked bytes
// (1.5 = 00 00 c0 3f, -2 = 00 00 00 c0, pi/2 = db 0f c9 3f), then the TRS_Q
// example's payload; malformed blocks are refused with named errors.
test('pose_root_moved: world (1.5, 0, -2) yaw pi/2 before the same TRS_Q payload', () => {
  const m = EX.get('pose_root_moved');
  assert.deepEqual([...m.subarray(8 + 26, 8 + 44)],
    [0x02, 0x00, 0x00, 0x00, 0xc0, 0x3f, 0, 0, 0, 0, 0x00, 0x00, 0x00, 0xc0, 0xdb, 0x0f, 0xc9, 0x3f]);
  assert.deepEqual([...m.subarray(8 + 44)], [...EX.get('pose_trs_q').subarray(8 + 28)]);
  const d = withSkeleton();
  const r = d.handleMessage(m);
  assert.equal(r.kind, 'pose');
  assert.equal(r.header.flags, POSE_FLAG_ROOT_MOVED);
  assert.deepEqual({ ...r.header.world }, { x: 1.5, y: 0, z: -2, yaw: Math.fround(Math.PI / 2) });
  const plain = withSkeleton().handleMessage(EX.get('pose_trs_q'));
  assert.deepEqual([...r.locals], [...plain.locals]);
  const err = (mm) => withSkeleton().handleMessage(mm).error;
  for (const at of [28, 32, 36, 40]) {
    assert.equal(err(poseWith('pose_root_moved', (b, v) => v.setFloat32(at, NaN, true))), 'non_finite', `NaN at ${at}`);
    assert.equal(err(poseWith('pose_root_moved', (b, v) => v.setFloat32(at, -Infinity, true))), 'non_finite', `-inf at ${at}`);
  }
  assert.equal(err(poseWith('pose_root_moved', (b, v) => v.setFloat32(40, 4, true))), 'out_of_range');
  assert.equal(withSkeleton().handleMessage(poseWith('pose_root_moved', (b, v) => v.setFloat32(40, -Math.PI, true))).kind, 'pose');
  // Cut inside the block: the body is too short for it.
  const cut = m.slice(0, 8 + 36); new DataView(cut.buffer).setUint32(0, 36, true);
  assert.equal(err(cut), 'truncated');
  // The flag cleared, the block reads as payload: 16 bytes too many.
  assert.equal(err(poseWith('pose_root_moved', (b, v) => v.setUint16(26, 0, true))), 'trailing_bytes');
});
