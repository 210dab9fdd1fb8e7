// posecast.js: the browser (and Node 20) side of the posecast wire protocol, version 1.
//
// Written from proto/PROTOCOL.md alone, as a second implementation independent of the C++
// one in proto/. No dependencies, no build step: an ES module that runs as it is.
//
//   encodeHello(name)        -> Uint8Array (a whole message, 8-byte framing header included)
//   encodeControl(object)    -> Uint8Array | {error}
//   new FrameReader()        splits a byte stream (TCP-like) into messages
//   new StreamDecoder()      decodes messages: WELCOME, CONTROL replies, SKELETON, POSE
//
// Errors are values, never exceptions: every decoding entry point returns either a result
// or a frozen object {error: NAME} whose NAME is one of PROTOCOL.md §4's decode error names
// (ERROR_NAMES), plus two names this module adds for receiver state that the document does
// not name: 'unknown_avatar' (a POSE for an avatar with no SKELETON yet; the CONTROL code of
// that name) and 'internal' (a bug in this module; never expected).
//
// Conventions (PROTOCOL.md §1): quaternions [x, y, z, w]; matrices are glTF column-major
// 4x4 (16 floats, fourth row 0 0 0 1), p' = M·p; local = T·R·S; world = world(parent)·local;
// palette = world(joint node)·inverse_bind.
//
// Allocation: a SKELETON allocates its avatar's typed arrays and result objects; a POSE for
// that avatar then decodes into them and allocates nothing. The returned pose result (and
// its header and arrays) is owned by the decoder and overwritten by the avatar's next POSE:
// copy what you need to keep. After a POSE that returned an error, that avatar's arrays
// hold a partial frame until its next good one.

export const MSG = Object.freeze({ HELLO: 1, WELCOME: 2, CONTROL: 3, SKELETON: 4, POSE: 5 });
export const ENCODING = Object.freeze({ MAT43_F32: 1, TRS_F32: 2, TRS_Q: 3, DELTA_RESERVED: 4 });
export const SPACE = Object.freeze({ LOCAL: 0, MODEL: 1, PALETTE: 2 });
export const ENCODING_NAMES = Object.freeze(['', 'MAT43_F32', 'TRS_F32', 'TRS_Q']);
export const SPACE_NAMES = Object.freeze(['local', 'model', 'palette']);

export const MAGIC = 0x54534350; // bytes 50 43 53 54, "PCST"
export const PROTOCOL_VERSION = 1;
export const HEADER_BYTES = 8;
export const MAX_BODY = 1048576; // §2: any message, CONTROL replies from the server included
export const MAX_CLIENT_BODY = 65536; // §2: what the server accepts from a client
export const POSE_HEADER_BYTES = 28;
/** POSE flags (§6): bit 0 blended (clip and sampleTime name the dominant layer only); bit 1 root moved
 * (an in-place pose at a world transform, a 16-byte block after the header); bits 2-3 log2 of the avatar's
 * update rate (level of detail: 0 every tick, 1 every 2nd, 2 every 4th; 3 reserved); bit 4 interpolated (a fill
 * frame between two exact ones, sent only to a "fill" subscription); the rest are reserved. */
export const POSE_FLAG_BLENDED = 1;
export const POSE_FLAG_ROOT_MOVED = 2;
export const POSE_FLAG_LOD_MASK = 12;
export const POSE_FLAG_INTERPOLATED = 16;
const KNOWN_POSE_FLAGS = POSE_FLAG_BLENDED | POSE_FLAG_ROOT_MOVED | POSE_FLAG_LOD_MASK | POSE_FLAG_INTERPOLATED;
/** The avatar's update rate (ticks per update) a frame's flags name. */
export function poseLodRate(flags) { return 1 << ((flags & POSE_FLAG_LOD_MASK) >> 2); }
/** §6: the world block of a root-moved frame: f32 x, y, z, yaw; |yaw| <= pi as an f32. */
export const WORLD_BLOCK_BYTES = 16;
const MAX_WORLD_YAW = Math.fround(Math.PI);
export const MAX_NODES = 1024;
export const MAX_CLIPS = 1024;

// §4, "Decode error names used in protocol_error messages".
export const ERROR_NAMES = Object.freeze([
  'truncated', 'too_large', 'bad_magic', 'unsupported_version', 'unknown_type', 'bad_reserved',
  'bad_count', 'out_of_range', 'non_finite', 'bad_string', 'trailing_bytes', 'bad_json',
  'bad_field', 'unsupported_encoding',
]);
const ERR = Object.create(null);
for (const name of [...ERROR_NAMES, 'unknown_avatar', 'internal']) ERR[name] = Object.freeze({ error: name });
export const ERRORS = Object.freeze(ERR);

/** True when `r` is an error value returned by this module. */
export function isError(r) { return r !== null && typeof r === 'object' && typeof r.error === 'string'; }

// Internal: decoders throw a Fail (one preallocated instance per name) and the public entry
// points turn it into the error value. Nothing else is thrown on purpose.
class Fail { constructor(name) { this.name = name; } }
const FAIL = Object.create(null);
for (const name of Object.keys(ERR)) FAIL[name] = new Fail(name);

function toError(e) { return e instanceof Fail ? ERR[e.name] : ERR.internal; }

// ---------------------------------------------------------------------------------------
// Byte reading. Little-endian, explicit bounds; floats through one 4-byte scratch buffer so
// that reading allocates nothing (a DataView per message would).

const LITTLE = new Uint8Array(new Uint32Array([1]).buffer)[0] === 1;
const scratchU8 = new Uint8Array(4);
const scratchF32 = new Float32Array(scratchU8.buffer, 0, 1);

function rdU16(b, o) { return b[o] | (b[o + 1] << 8); }
function rdI16(b, o) { return (rdU16(b, o) << 16) >> 16; }
function rdU32(b, o) { return (b[o] | (b[o + 1] << 8) | (b[o + 2] << 16) | (b[o + 3] << 24)) >>> 0; }
function rdI32(b, o) { return b[o] | (b[o + 1] << 8) | (b[o + 2] << 16) | (b[o + 3] << 24); }
/** u64 as a Number: exact below 2^53 (tick and µs counters stay below it for centuries). */
function rdU64n(b, o) { return rdU32(b, o + 4) * 4294967296 + rdU32(b, o); }
function rdU64big(b, o) { return (BigInt(rdU32(b, o + 4)) << 32n) | BigInt(rdU32(b, o)); }
const rdF32 = LITTLE
  ? (b, o) => { scratchU8[0] = b[o]; scratchU8[1] = b[o + 1]; scratchU8[2] = b[o + 2]; scratchU8[3] = b[o + 3]; return scratchF32[0]; }
  : (b, o) => { scratchU8[3] = b[o]; scratchU8[2] = b[o + 1]; scratchU8[1] = b[o + 2]; scratchU8[0] = b[o + 3]; return scratchF32[0]; };

function wrU16(b, o, v) { b[o] = v & 255; b[o + 1] = (v >>> 8) & 255; }
function wrU32(b, o, v) { b[o] = v & 255; b[o + 1] = (v >>> 8) & 255; b[o + 2] = (v >>> 16) & 255; b[o + 3] = (v >>> 24) & 255; }

const utf8Encoder = new TextEncoder();
const utf8Decoder = new TextDecoder('utf-8', { fatal: true, ignoreBOM: true });

function decodeUtf8(b, o, n) {
  try { return utf8Decoder.decode(b.subarray(o, o + n)); } catch { throw FAIL.bad_string; }
}

/** A bounds-checked cursor for the once-per-avatar messages (WELCOME, SKELETON). */
class Cursor {
  constructor(b, o, end) { this.b = b; this.o = o; this.end = end; }
  need(n) { if (this.end - this.o < n) throw FAIL.truncated; }
  u8() { this.need(1); return this.b[this.o++]; }
  u16() { this.need(2); const v = rdU16(this.b, this.o); this.o += 2; return v; }
  i16() { this.need(2); const v = rdI16(this.b, this.o); this.o += 2; return v; }
  u32() { this.need(4); const v = rdU32(this.b, this.o); this.o += 4; return v; }
  i32() { this.need(4); const v = rdI32(this.b, this.o); this.o += 4; return v; }
  u64n() { this.need(8); const v = rdU64n(this.b, this.o); this.o += 8; return v; }
  u64big() { this.need(8); const v = rdU64big(this.b, this.o); this.o += 8; return v; }
  f32() {
    this.need(4); const v = rdF32(this.b, this.o); this.o += 4;
    if (!Number.isFinite(v)) throw FAIL.non_finite;
    return v;
  }
  f32s(n) { const a = new Float32Array(n); for (let i = 0; i < n; i++) a[i] = this.f32(); return a; }
  str8() { const n = this.u8(); this.need(n); const s = decodeUtf8(this.b, this.o, n); this.o += n; return s; }
  done() { if (this.o !== this.end) throw FAIL.trailing_bytes; }
}

function asBytes(x) {
  if (x instanceof Uint8Array) return x;
  if (x instanceof ArrayBuffer) return new Uint8Array(x);
  if (ArrayBuffer.isView(x)) return new Uint8Array(x.buffer, x.byteOffset, x.byteLength);
  return null;
}

// ---------------------------------------------------------------------------------------
// Framing (§2): u32 body_length, u16 type, u16 reserved, then the body.

/**
 * Checks an 8-byte header at b[o..o+8). Returns null when it is acceptable, else an error
 * value. Order: too_large, unknown_type, bad_reserved (the length is judged first because a
 * receiver must refuse an oversized header before reading its body).
 */
function headerError(b, o, maxBody) {
  const len = rdU32(b, o), type = rdU16(b, o + 4), reserved = rdU16(b, o + 6);
  if (len > maxBody) return ERR.too_large;
  if (type < MSG.HELLO || type > MSG.POSE) return ERR.unknown_type;
  if (reserved !== 0) return ERR.bad_reserved;
  return null;
}

/** Prepends the framing header to `body` (a Uint8Array). */
export function encodeMessage(type, body) {
  const out = new Uint8Array(HEADER_BYTES + body.length);
  wrU32(out, 0, body.length); wrU16(out, 4, type); wrU16(out, 6, 0);
  out.set(body, HEADER_BYTES);
  return out;
}

/**
 * Splits a byte stream into messages. push(chunk) appends bytes; next() returns the next
 * whole message as {type, bytes, offset, length} (the body is bytes[offset, offset+length);
 * the object and the buffer are reused: valid until the next push/next), or null when more
 * bytes are needed, or an error value. An error is sticky: the stream cannot be resynchronised
 * and the connection should be closed (§2).
 */
export class FrameReader {
  constructor({ maxBody = MAX_BODY } = {}) {
    this.maxBody = maxBody;
    this.buf = new Uint8Array(4096);
    this.start = 0; this.end = 0;
    this.error = null;
    this.frame = { type: 0, bytes: this.buf, offset: 0, length: 0 };
  }
  push(chunk) {
    const c = asBytes(chunk);
    if (c === null) { this.error = this.error || ERR.internal; return; }
    const live = this.end - this.start;
    if (this.end + c.length > this.buf.length) {
      if (live + c.length <= this.buf.length) {
        this.buf.copyWithin(0, this.start, this.end);
      } else {
        let cap = this.buf.length * 2;
        while (cap < live + c.length) cap *= 2;
        const nb = new Uint8Array(cap);
        nb.set(this.buf.subarray(this.start, this.end));
        this.buf = nb; this.frame.bytes = nb;
      }
      this.start = 0; this.end = live;
    }
    this.buf.set(c, this.end);
    this.end += c.length;
  }
  next() {
    if (this.error) return this.error;
    const avail = this.end - this.start;
    if (avail < HEADER_BYTES) return null;
    const e = headerError(this.buf, this.start, this.maxBody);
    if (e) { this.error = e; return e; }
    const len = rdU32(this.buf, this.start);
    if (avail < HEADER_BYTES + len) return null;
    const f = this.frame;
    f.type = rdU16(this.buf, this.start + 4);
    f.bytes = this.buf; f.offset = this.start + HEADER_BYTES; f.length = len;
    this.start += HEADER_BYTES + len;
    if (this.start === this.end) { this.start = 0; this.end = 0; }
    return f;
  }
  /** Bytes buffered but not yet returned as a message. */
  get pending() { return this.end - this.start; }
}

// ---------------------------------------------------------------------------------------
// Client -> server: HELLO and CONTROL.

/**
 * HELLO (§3). `name` is free text for the server's logs; it is cut at a character boundary
 * to fit str8's 255 bytes. Returns the whole message, or an error value for bad versions.
 */
export function encodeHello(name = '', { versionMin = PROTOCOL_VERSION, versionMax = PROTOCOL_VERSION } = {}) {
  if (!Number.isInteger(versionMin) || !Number.isInteger(versionMax) || versionMin < 0 ||
      versionMax > 65535 || versionMin > versionMax) return ERR.out_of_range;
  let text = utf8Encoder.encode(String(name));
  if (text.length > 255) {
    let n = 255;
    while (n > 0 && (text[n] & 0xc0) === 0x80) n--; // do not split a UTF-8 sequence
    text = text.subarray(0, n);
  }
  const body = new Uint8Array(9 + text.length);
  wrU32(body, 0, MAGIC); wrU16(body, 4, versionMin); wrU16(body, 6, versionMax);
  body[8] = text.length; body.set(text, 9);
  return encodeMessage(MSG.HELLO, body);
}

/**
 * CONTROL request (§4): `obj` is a plain object, serialised with JSON.stringify (so its key
 * order is kept). Returns the whole message, or {error:'bad_json'} (not an object, or not
 * serialisable) / {error:'too_large'} (over the 65,536 bytes the server accepts).
 */
export function encodeControl(obj) {
  if (obj === null || typeof obj !== 'object' || Array.isArray(obj)) return ERR.bad_json;
  let text;
  try { text = JSON.stringify(obj); } catch { return ERR.bad_json; }
  const body = utf8Encoder.encode(text);
  if (body.length > MAX_CLIENT_BODY) return ERR.too_large;
  return encodeMessage(MSG.CONTROL, body);
}

/** HELLO body decoder, for symmetry and tests (a client never receives one). */
export function decodeHello(body, offset = 0, length = body.length - offset) {
  try {
    const c = new Cursor(body, offset, offset + length);
    const magic = c.u32();
    if (magic !== MAGIC) throw FAIL.bad_magic;
    const versionMin = c.u16(), versionMax = c.u16();
    if (versionMax < versionMin) throw FAIL.out_of_range;
    const clientName = c.str8();
    c.done();
    return { kind: 'hello', versionMin, versionMax, clientName };
  } catch (e) { return toError(e); }
}

// ---------------------------------------------------------------------------------------
// Server -> client: WELCOME, CONTROL reply, SKELETON.

function decodeWelcomeBody(b, o, n) {
  const c = new Cursor(b, o, o + n);
  if (c.u32() !== MAGIC) throw FAIL.bad_magic;
  const version = c.u16();
  if (version !== PROTOCOL_VERSION) throw FAIL.unsupported_version;
  const tickHz = c.u16();
  if (tickHz < 24 || tickHz > 240) throw FAIL.out_of_range;
  const serverId = c.u64big();
  const serverTimeUs = c.u64n();
  const tick = c.u64n();
  const serverName = c.str8();
  c.done();
  return { kind: 'welcome', version, tickHz, serverId, serverTimeUs, tick, serverName };
}

function decodeControlBody(b, o, n) {
  const text = decodeUtf8(b, o, n);
  let json;
  try { json = JSON.parse(text); } catch { throw FAIL.bad_json; }
  if (json === null || typeof json !== 'object' || Array.isArray(json)) throw FAIL.bad_json;
  return { kind: 'reply', json };
}

function decodeSkeletonBody(b, o, n) {
  const c = new Cursor(b, o, o + n);
  const avatarId = c.u32();
  const avatarName = c.str8(), source = c.str8(), skinName = c.str8();
  const N = c.u16();
  if (N < 1 || N > MAX_NODES) throw FAIL.bad_count;
  c.need(N * 49); // the smallest node: i16 + i32 + i16 + empty str8 + 10 f32
  const nodes = new Array(N);
  for (let i = 0; i < N; i++) {
    const parent = c.i16(), gltfNode = c.i32(), joint = c.i16(), name = c.str8();
    if (parent < -1 || parent >= i || gltfNode < 0 || joint < -1) throw FAIL.out_of_range;
    const translation = c.f32s(3), rotation = c.f32s(4), scale = c.f32s(3);
    const len = Math.hypot(rotation[0], rotation[1], rotation[2], rotation[3]);
    if (Math.abs(len - 1) > 1e-3) throw FAIL.out_of_range;
    nodes[i] = { parent, gltfNode, joint, name, translation, rotation, scale };
  }
  const J = c.u16();
  if (J < 1 || J > N) throw FAIL.bad_count;
  c.need(J * 50);
  const joints = new Array(J);
  for (let j = 0; j < J; j++) {
    const node = c.u16();
    if (node >= N || nodes[node].joint !== j) throw FAIL.out_of_range;
    joints[j] = { node, inverseBind: c.f32s(12) };
  }
  for (let i = 0; i < N; i++) { // every joint-carrying node is the node of its joint
    const j = nodes[i].joint;
    if (j !== -1 && (j >= J || joints[j].node !== i)) throw FAIL.out_of_range;
  }
  const C = c.u16();
  if (C > MAX_CLIPS) throw FAIL.bad_count;
  c.need(C * 7);
  const clips = new Array(C);
  for (let k = 0; k < C; k++) {
    const index = c.u16(), name = c.str8(), duration = c.f32();
    if (duration < 0) throw FAIL.out_of_range;
    clips[k] = { index, name, duration };
  }
  const rotationBits = c.u8(), translationBits = c.u8();
  if (rotationBits < 8 || rotationBits > 20 || translationBits < 8 || translationBits > 24) throw FAIL.out_of_range;
  const translationMin = c.f32s(3), translationMax = c.f32s(3);
  for (let a = 0; a < 3; a++) if (!(translationMin[a] <= translationMax[a])) throw FAIL.out_of_range;
  c.done();
  return {
    avatarId, avatarName, source, skinName, nodes, joints, clips,
    rotationBits, translationBits, translationMin, translationMax,
  };
}

/** Decodes a WELCOME, CONTROL or SKELETON body on its own (no decoder state). */
export function decodeBody(type, body, offset = 0, length = body.length - offset) {
  try {
    if (length > MAX_BODY) return ERR.too_large;
    if (type === MSG.WELCOME) return decodeWelcomeBody(body, offset, length);
    if (type === MSG.CONTROL) return decodeControlBody(body, offset, length);
    if (type === MSG.SKELETON) return { kind: 'skeleton', skeleton: decodeSkeletonBody(body, offset, length) };
    if (type === MSG.HELLO) return decodeHello(body, offset, length);
    return ERR.unknown_type;
  } catch (e) { return toError(e); }
}

// ---------------------------------------------------------------------------------------
// Matrices: column-major 4x4 in Float32Array at an offset; only the affine part is computed,
// the fourth row stays 0 0 0 1.

// Matrices are allocated with their fourth row (0 0 0 1) in place and the functions below
// write only the 12 affine entries.

/** out[oo..] = P[po..] · T·R·S(locals[lo..lo+10) = t(3), r(4, [x,y,z,w]), s(3)); P = null: identity. */
function composeTRS(out, oo, P, po, L, lo) {
  const x = L[lo + 3], y = L[lo + 4], z = L[lo + 5], w = L[lo + 6];
  const sx = L[lo + 7], sy = L[lo + 8], sz = L[lo + 9];
  const x2 = x + x, y2 = y + y, z2 = z + z;
  const xx = x * x2, yy = y * y2, zz = z * z2, xy = x * y2, xz = x * z2, yz = y * z2;
  const wx = w * x2, wy = w * y2, wz = w * z2;
  const m0 = (1 - yy - zz) * sx, m1 = (xy + wz) * sx, m2 = (xz - wy) * sx;
  const m4 = (xy - wz) * sy, m5 = (1 - xx - zz) * sy, m6 = (yz + wx) * sy;
  const m8 = (xz + wy) * sz, m9 = (yz - wx) * sz, m10 = (1 - xx - yy) * sz;
  const tx = L[lo], ty = L[lo + 1], tz = L[lo + 2];
  if (P === null) {
    out[oo] = m0; out[oo + 1] = m1; out[oo + 2] = m2;
    out[oo + 4] = m4; out[oo + 5] = m5; out[oo + 6] = m6;
    out[oo + 8] = m8; out[oo + 9] = m9; out[oo + 10] = m10;
    out[oo + 12] = tx; out[oo + 13] = ty; out[oo + 14] = tz;
    return;
  }
  const a0 = P[po], a1 = P[po + 1], a2 = P[po + 2], a4 = P[po + 4], a5 = P[po + 5], a6 = P[po + 6];
  const a8 = P[po + 8], a9 = P[po + 9], a10 = P[po + 10];
  out[oo] = a0 * m0 + a4 * m1 + a8 * m2; out[oo + 1] = a1 * m0 + a5 * m1 + a9 * m2; out[oo + 2] = a2 * m0 + a6 * m1 + a10 * m2;
  out[oo + 4] = a0 * m4 + a4 * m5 + a8 * m6; out[oo + 5] = a1 * m4 + a5 * m5 + a9 * m6; out[oo + 6] = a2 * m4 + a6 * m5 + a10 * m6;
  out[oo + 8] = a0 * m8 + a4 * m9 + a8 * m10; out[oo + 9] = a1 * m8 + a5 * m9 + a9 * m10; out[oo + 10] = a2 * m8 + a6 * m9 + a10 * m10;
  out[oo + 12] = a0 * tx + a4 * ty + a8 * tz + P[po + 12];
  out[oo + 13] = a1 * tx + a5 * ty + a9 * tz + P[po + 13];
  out[oo + 14] = a2 * tx + a6 * ty + a10 * tz + P[po + 14];
}

/** out[oo..] = A[ao..] · B[bo..] (affine; out may be A's array but not the same matrix). */
function mulAffine(out, oo, A, ao, B, bo) {
  const a0 = A[ao], a1 = A[ao + 1], a2 = A[ao + 2], a4 = A[ao + 4], a5 = A[ao + 5], a6 = A[ao + 6];
  const a8 = A[ao + 8], a9 = A[ao + 9], a10 = A[ao + 10];
  const b0 = B[bo], b1 = B[bo + 1], b2 = B[bo + 2], b4 = B[bo + 4], b5 = B[bo + 5], b6 = B[bo + 6];
  const b8 = B[bo + 8], b9 = B[bo + 9], b10 = B[bo + 10], b12 = B[bo + 12], b13 = B[bo + 13], b14 = B[bo + 14];
  out[oo] = a0 * b0 + a4 * b1 + a8 * b2; out[oo + 1] = a1 * b0 + a5 * b1 + a9 * b2; out[oo + 2] = a2 * b0 + a6 * b1 + a10 * b2;
  out[oo + 4] = a0 * b4 + a4 * b5 + a8 * b6; out[oo + 5] = a1 * b4 + a5 * b5 + a9 * b6; out[oo + 6] = a2 * b4 + a6 * b5 + a10 * b6;
  out[oo + 8] = a0 * b8 + a4 * b9 + a8 * b10; out[oo + 9] = a1 * b8 + a5 * b9 + a9 * b10; out[oo + 10] = a2 * b8 + a6 * b9 + a10 * b10;
  out[oo + 12] = a0 * b12 + a4 * b13 + a8 * b14 + A[ao + 12];
  out[oo + 13] = a1 * b12 + a5 * b13 + a9 * b14 + A[ao + 13];
  out[oo + 14] = a2 * b12 + a6 * b13 + a10 * b14 + A[ao + 14];
}

/** Float32Array(count·16) of matrices whose fourth rows are 0 0 0 1. */
function matrices(count) {
  const m = new Float32Array(count * 16);
  for (let k = 15; k < m.length; k += 16) m[k] = 1;
  return m;
}

function copyMat(out, oo, A, ao) { for (let k = 0; k < 16; k++) out[oo + k] = A[ao + k]; }

/** Fills a 16-float column-major matrix from the wire's 4x3 (12 floats) at b[o..o+48). */
function readMat43(out, oo, b, o) {
  for (let col = 0; col < 4; col++) {
    for (let r = 0; r < 3; r++) {
      const v = rdF32(b, o); o += 4;
      if (!Number.isFinite(v)) throw FAIL.non_finite;
      out[oo + col * 4 + r] = v;
    }
  }
}

// ---------------------------------------------------------------------------------------
// TRS_Q bit stream (§6): bit i is bit (i mod 8) of byte floor(i/8), fields LSB first.
// A field (at most 24 bits) starting at absolute bit `pos` is read from the 32-bit window of
// the four bytes at pos >> 3 (7 + 24 < 32). The caller checks that the field lies inside the
// payload; the window's bytes past `end` are taken as zero, never read.

function field(b, end, pos, n) {
  const i = pos >>> 3;
  let w;
  if (i + 4 <= end) w = b[i] | (b[i + 1] << 8) | (b[i + 2] << 16) | (b[i + 3] << 24);
  else {
    w = 0;
    for (let k = 0; i + k < end; k++) w |= b[i + k] << (8 * k);
  }
  return (w >>> (pos & 7)) & ((1 << n) - 1);
}

const INV_SQRT2 = Math.SQRT1_2;
const HALF_POW = new Float64Array(31);
for (let e = 0; e < 31; e++) HALF_POW[e] = 2 ** (e - 15);

/** IEEE 754 binary16 -> Number; NaN for infinity/NaN patterns (the caller rejects them). */
function halfToNumber(h) {
  const e = (h >>> 10) & 31, m = h & 1023;
  let v;
  if (e === 0) v = m * 5.960464477539063e-8; // 2^-24
  else if (e === 31) return NaN;
  else v = (1 + m / 1024) * HALF_POW[e];
  return (h & 0x8000) ? -v : v;
}

// All 65,536 halves as f32 (256 KiB, built on the first scale seen): a table read keeps the
// value unboxed in the decode loop, where a call returning a double may allocate.
let HALF_TABLE = null;
function buildHalfTable() {
  HALF_TABLE = new Float32Array(65536);
  for (let h = 0; h < 65536; h++) HALF_TABLE[h] = halfToNumber(h);
  return HALF_TABLE;
}

// ---------------------------------------------------------------------------------------
// The stream decoder.

class AvatarState {
  constructor(sk) {
    this.skeleton = sk;
    const N = sk.nodes.length, J = sk.joints.length;
    this.N = N; this.J = J;
    this.parents = new Int16Array(N);
    this.restT = new Float64Array(N * 3);
    for (let i = 0; i < N; i++) {
      const nd = sk.nodes[i];
      this.parents[i] = nd.parent;
      this.restT[i * 3] = nd.translation[0]; this.restT[i * 3 + 1] = nd.translation[1]; this.restT[i * 3 + 2] = nd.translation[2];
    }
    this.jointNode = new Uint16Array(J);
    this.inverseBind = matrices(J);
    for (let j = 0; j < J; j++) {
      const jt = sk.joints[j], m = jt.inverseBind;
      this.jointNode[j] = jt.node;
      for (let col = 0; col < 4; col++) {
        for (let r = 0; r < 3; r++) this.inverseBind[j * 16 + col * 4 + r] = m[col * 3 + r];
      }
    }
    this.R = sk.rotationBits; this.B = sk.translationBits;
    this.rotScale = Math.SQRT2 / (2 ** this.R - 1);
    // v = lo + k / (2^B − 1) · (hi − lo) as lo + k · step; step = 0 when hi = lo, so v = lo.
    this.tLo = Float64Array.from(sk.translationMin);
    this.tStep = new Float64Array(3);
    for (let a = 0; a < 3; a++) this.tStep[a] = (sk.translationMax[a] - sk.translationMin[a]) / (2 ** this.B - 1);

    this.locals = new Float32Array(N * 10);     // per node: t(3) r(4) s(3)
    this.localMatrices = matrices(N);
    this.world = matrices(N);      // per node
    this.jointWorld = matrices(J); // per joint, skin order
    this.palette = matrices(J);    // per joint, skin order
    // world: {x, y, z, yaw} of a root-moved frame (flags bit 1), else null.
    this.worldTransform = { x: 0, y: 0, z: 0, yaw: 0 };
    this.header = { avatarId: sk.avatarId, sequence: 0, tick: 0, clip: 0, encoding: 0, space: 0, sampleTime: 0, count: 0, flags: 0, world: null };
    this.result = {
      kind: 'pose', avatarId: sk.avatarId, header: this.header, skeleton: sk,
      locals: null, localMatrices: null, world: null, jointWorld: null, palette: null,
    };
  }
}

/**
 * Decodes the server's messages and keeps one AvatarState per avatar id (its SKELETON and
 * the preallocated arrays its POSE frames decode into).
 *
 * handle(type, body[, offset, length]) and handleMessage(message) return one of
 *   {kind:'welcome', version, tickHz, serverId (BigInt), serverTimeUs, tick, serverName}
 *   {kind:'reply', json}                                      a CONTROL reply (any object)
 *   {kind:'skeleton', avatarId, skeleton}
 *   {kind:'pose', avatarId, header, skeleton, locals, localMatrices, world, jointWorld, palette}
 *   {error: NAME}
 * A pose's arrays (null where the frame's space does not give them):
 *   locals      Float32Array(10·nodes): t xyz, r xyzw, s xyz        TRS_F32 / TRS_Q frames
 *   localMatrices Float32Array(16·nodes): T·R·S per node            MAT43_F32 local frames
 *   world       Float32Array(16·nodes): world matrix per node        local-space frames
 *   jointWorld  Float32Array(16·joints): world matrix per joint      local and model frames
 *   palette     Float32Array(16·joints): world · inverse_bind        every frame
 * header: {avatarId, sequence, tick, clip, encoding, space, sampleTime, count, flags, world}; world is
 * {x, y, z, yaw} for a root-moved frame (the avatar's place: draw the in-place pose under
 * T(x, y, z)·Ry(yaw)) and null otherwise; tick is a
 * Number (exact below 2^53). Option {rebuild: false} skips world/jointWorld/palette for
 * local frames (decode only).
 */
export class StreamDecoder {
  constructor({ rebuild = true } = {}) {
    this.rebuild = rebuild;
    this.avatars = new Map();
  }

  /** A whole message, framing header included (a WebSocket binary message). */
  handleMessage(message) {
    const b = asBytes(message);
    if (b === null) return ERR.internal;
    if (b.length < HEADER_BYTES) return ERR.truncated;
    const e = headerError(b, 0, MAX_BODY);
    if (e) return e;
    const len = rdU32(b, 0);
    if (b.length < HEADER_BYTES + len) return ERR.truncated;
    if (b.length > HEADER_BYTES + len) return ERR.trailing_bytes;
    return this.handle(rdU16(b, 4), b, HEADER_BYTES, len);
  }

  /** A frame from FrameReader.next(). */
  handleFrame(f) { return isError(f) ? f : this.handle(f.type, f.bytes, f.offset, f.length); }

  /** One message body of the given type: body[offset, offset + length). */
  handle(type, body, offset = 0, length = undefined) {
    try {
      const b = body instanceof Uint8Array ? body : asBytes(body);
      if (b === null) return ERR.internal;
      if (length === undefined) length = b.length - offset;
      if (!(offset >= 0 && length >= 0 && offset + length <= b.length)) return ERR.internal;
      body = b;
      if (length > MAX_BODY) return ERR.too_large;
      switch (type) {
        case MSG.POSE: return this._pose(body, offset, length);
        case MSG.SKELETON: {
          const sk = decodeSkeletonBody(body, offset, length);
          this.avatars.set(sk.avatarId, new AvatarState(sk));
          return { kind: 'skeleton', avatarId: sk.avatarId, skeleton: sk };
        }
        case MSG.WELCOME: return decodeWelcomeBody(body, offset, length);
        case MSG.CONTROL: return decodeControlBody(body, offset, length);
        default: return ERR.unknown_type; // HELLO included: a server never sends one
      }
    } catch (e) { return toError(e); }
  }

  /** The SKELETON in effect for an avatar id, or undefined. */
  skeleton(avatarId) { const s = this.avatars.get(avatarId); return s && s.skeleton; }

  _pose(b, o, n) {
    if (n < POSE_HEADER_BYTES) throw FAIL.truncated;
    const avatarId = rdU32(b, o);
    const encoding = b[o + 18], space = b[o + 19];
    if (encoding < ENCODING.MAT43_F32 || encoding > ENCODING.TRS_Q) throw FAIL.unsupported_encoding;
    if (space > SPACE.PALETTE) throw FAIL.out_of_range;
    if (encoding !== ENCODING.MAT43_F32 && space !== SPACE.LOCAL) throw FAIL.unsupported_encoding;
    const flags = rdU16(b, o + 26);
    if ((flags & ~KNOWN_POSE_FLAGS) !== 0 || (flags & POSE_FLAG_LOD_MASK) === POSE_FLAG_LOD_MASK) throw FAIL.bad_reserved;
    const sampleTime = rdF32(b, o + 20);
    if (!Number.isFinite(sampleTime)) throw FAIL.non_finite;
    const st = this.avatars.get(avatarId);
    if (st === undefined) throw FAIL.unknown_avatar;
    const count = rdU16(b, o + 24);
    if (count !== (space === SPACE.LOCAL ? st.N : st.J)) throw FAIL.bad_count;

    const h = st.header;
    h.sequence = rdU32(b, o + 4); h.tick = rdU64n(b, o + 8); h.clip = rdU16(b, o + 16);
    h.encoding = encoding; h.space = space; h.sampleTime = sampleTime; h.count = count; h.flags = flags;
    let p = o + POSE_HEADER_BYTES, pn = n - POSE_HEADER_BYTES;
    h.world = null;
    if (flags & POSE_FLAG_ROOT_MOVED) {
      if (pn < WORLD_BLOCK_BYTES) throw FAIL.truncated;
      const w = st.worldTransform;
      w.x = rdF32(b, p); w.y = rdF32(b, p + 4); w.z = rdF32(b, p + 8); w.yaw = rdF32(b, p + 12);
      if (!Number.isFinite(w.x) || !Number.isFinite(w.y) || !Number.isFinite(w.z) || !Number.isFinite(w.yaw)) throw FAIL.non_finite;
      if (Math.abs(w.yaw) > MAX_WORLD_YAW) throw FAIL.out_of_range;
      h.world = w;
      p += WORLD_BLOCK_BYTES; pn -= WORLD_BLOCK_BYTES;
    }
    const r = st.result;
    r.locals = null; r.localMatrices = null; r.world = null; r.jointWorld = null; r.palette = null;

    if (encoding === ENCODING.TRS_Q) { decodeTRSQ(st, b, p, pn); r.locals = st.locals; }
    else if (encoding === ENCODING.TRS_F32) { decodeTRSF32(st, b, p, pn); r.locals = st.locals; }
    else {
      if (pn < count * 48) throw FAIL.truncated;
      if (pn > count * 48) throw FAIL.trailing_bytes;
      const target = space === SPACE.LOCAL ? st.localMatrices : space === SPACE.MODEL ? st.jointWorld : st.palette;
      for (let i = 0; i < count; i++) readMat43(target, i * 16, b, p + i * 48);
      if (space === SPACE.LOCAL) r.localMatrices = st.localMatrices;
      else if (space === SPACE.MODEL) { palette(st); r.jointWorld = st.jointWorld; r.palette = st.palette; }
      else if (space === SPACE.PALETTE) r.palette = st.palette;
    }
    if (space === SPACE.LOCAL && this.rebuild) {
      if (encoding === ENCODING.MAT43_F32) worldFromMatrices(st); else worldFromTRS(st);
      palette(st);
      r.world = st.world; r.jointWorld = st.jointWorld; r.palette = st.palette;
    }
    return r;
  }
}

function decodeTRSF32(st, b, p, pn) {
  const N = st.N, L = st.locals;
  if (pn < N * 40) throw FAIL.truncated;
  if (pn > N * 40) throw FAIL.trailing_bytes;
  for (let i = 0, o = p; i < N; i++) {
    for (let k = 0; k < 10; k++, o += 4) {
      const v = rdF32(b, o);
      if (!Number.isFinite(v)) throw FAIL.non_finite;
      L[i * 10 + k] = v;
    }
    const q = i * 10 + 3;
    const len = Math.hypot(L[q], L[q + 1], L[q + 2], L[q + 3]);
    if (Math.abs(len - 1) > 1e-3) throw FAIL.out_of_range;
  }
}

function decodeTRSQ(st, b, p, pn) {
  const N = st.N, L = st.locals, R = st.R, B = st.B, rs = st.rotScale, rest = st.restT;
  const lo0 = st.tLo[0], lo1 = st.tLo[1], lo2 = st.tLo[2];
  const st0 = st.tStep[0], st1 = st.tStep[1], st2 = st.tStep[2];
  const end = p + pn, endBit = end * 8, rotBits = 4 + 3 * R, tBits = 3 * B;
  let pos = p * 8;
  for (let i = 0, o = 0; i < N; i++, o += 10) {
    if (pos + 4 > endBit) throw FAIL.truncated;
    const flags = field(b, end, pos, 4);
    if (pos + rotBits + ((flags & 1) ? tBits : 0) + ((flags & 2) ? 48 : 0) > endBit) throw FAIL.truncated;
    pos += 4;
    const a = field(b, end, pos, R) * rs - INV_SQRT2; pos += R;
    const c = field(b, end, pos, R) * rs - INV_SQRT2; pos += R;
    const d = field(b, end, pos, R) * rs - INV_SQRT2; pos += R;
    const big = Math.sqrt(Math.max(0, 1 - (a * a + c * c + d * d)));
    let x, y, z, w;
    switch (flags >>> 2) {
      case 0: x = big; y = a; z = c; w = d; break;
      case 1: x = a; y = big; z = c; w = d; break;
      case 2: x = a; y = c; z = big; w = d; break;
      default: x = a; y = c; z = d; w = big;
    }
    let inv = 1 / Math.sqrt(x * x + y * y + z * z + w * w);
    if (w < 0) inv = -inv;
    L[o + 3] = x * inv; L[o + 4] = y * inv; L[o + 5] = z * inv; L[o + 6] = w * inv;
    if (flags & 1) {
      L[o] = lo0 + field(b, end, pos, B) * st0; pos += B;
      L[o + 1] = lo1 + field(b, end, pos, B) * st1; pos += B;
      L[o + 2] = lo2 + field(b, end, pos, B) * st2; pos += B;
    } else {
      L[o] = rest[i * 3]; L[o + 1] = rest[i * 3 + 1]; L[o + 2] = rest[i * 3 + 2];
    }
    if (flags & 2) {
      const H = HALF_TABLE || buildHalfTable();
      const sx = H[field(b, end, pos, 16)], sy = H[field(b, end, pos + 16, 16)], sz = H[field(b, end, pos + 32, 16)];
      pos += 48;
      if (sx !== sx || sy !== sy || sz !== sz) throw FAIL.non_finite;
      L[o + 7] = sx; L[o + 8] = sy; L[o + 9] = sz;
    } else {
      L[o + 7] = 1; L[o + 8] = 1; L[o + 9] = 1;
    }
  }
  if ((pos + 7) >>> 3 !== end) throw FAIL.trailing_bytes;
}

function worldFromTRS(st) {
  const W = st.world, L = st.locals, P = st.parents;
  for (let i = 0; i < st.N; i++) {
    const par = P[i];
    composeTRS(W, i * 16, par < 0 ? null : W, par * 16, L, i * 10);
  }
  gatherJoints(st);
}

function worldFromMatrices(st) {
  const W = st.world, Lm = st.localMatrices, P = st.parents;
  for (let i = 0; i < st.N; i++) {
    const par = P[i];
    if (par < 0) copyMat(W, i * 16, Lm, i * 16);
    else mulAffine(W, i * 16, W, par * 16, Lm, i * 16);
  }
  gatherJoints(st);
}

function gatherJoints(st) {
  const W = st.world, JW = st.jointWorld, jn = st.jointNode;
  for (let j = 0; j < st.J; j++) copyMat(JW, j * 16, W, jn[j] * 16);
}

function palette(st) {
  const JW = st.jointWorld, IB = st.inverseBind, Pal = st.palette;
  for (let j = 0; j < st.J; j++) mulAffine(Pal, j * 16, JW, j * 16, IB, j * 16);
}

// ---------------------------------------------------------------------------------------
// Small helpers a viewer needs.

/** (a − b) mod 2^32: the sequence step from b to a (§6). */
export function sequenceStep(a, b) { return (a - b) >>> 0; }
/** True when sequence a is newer than b (§6: (a − b) mod 2^32 < 2^31). */
export function sequenceNewer(a, b) { const d = (a - b) >>> 0; return d !== 0 && d < 0x80000000; }

// Exposed for the tests and the benchmark's encoder; not part of the stable API.
export const _internal = { halfToNumber, composeTRS, mulAffine };
