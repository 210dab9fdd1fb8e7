// node --test web/test/
// posecast.js and pose_math.js on a stream captured from a live posecast-server
// (fixtures/live_demo.bin, by web/browser-test/capture_live.mjs: two demo avatars, two frames
// each in every encoding and space), against what the capture recorded independently: each
// POSE's header read straight from the bytes, and `posecast-client sample` of the demo avatar
// (fixtures/demo.glb) at the frame's clip and sample time, within the encoding's stated error
// (web/browser-test/reference.mjs).
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { readFileSync } from 'node:fs';
import { fileURLToPath } from 'node:url';
import { FrameReader, StreamDecoder, isError, ENCODING_NAMES, SPACE_NAMES } from '../posecast.js';
import { PoseAdapter } from '../pose_math.js';
import { gltfHierarchy, compareTrsQ, compareExact } from '../browser-test/reference.mjs';

const fixture = (name) => readFileSync(fileURLToPath(new URL(`fixtures/${name}`, import.meta.url)));
const STREAM = fixture('live_demo.bin');
const REF = JSON.parse(fixture('live_demo.json'));
const GLTF = gltfHierarchy(fixture('demo.glb'));

/** Decodes the capture fed in chunks of random sizes (seeded), as a socket would deliver it. */
function decodeCapture(seed) {
  const reader = new FrameReader(), decoder = new StreamDecoder(), out = [];
  const adapters = new Map();
  for (let o = 0; o < STREAM.length;) {
    seed = (seed * 1103515245 + 12345) % 2147483648;
    const n = 1 + (seed % 700);
    reader.push(STREAM.subarray(o, o + n));
    o += n;
    for (let f; (f = reader.next());) {
      const r = decoder.handleFrame(f);
      if (isError(r)) assert.fail(`message ${out.length}: ${r.error}`);
      if (r.kind === 'skeleton') adapters.set(r.avatarId, new PoseAdapter(r.skeleton));
      if (r.kind !== 'pose') { out.push({ kind: r.kind, json: r.json, skeleton: r.skeleton, tickHz: r.tickHz }); continue; }
      // Copy out: the decoder reuses a pose's arrays for the avatar's next frame.
      const a = adapters.get(r.avatarId), L = a.locals(r);
      out.push({
        kind: 'pose', header: { ...r.header }, world: Array.from(a.jointWorld(r)),
        local: Array.from({ length: a.N }, (_, i) => ({ t: Array.from(L.subarray(i * 10, i * 10 + 3)), r: Array.from(L.subarray(i * 10 + 3, i * 10 + 7)), s: Array.from(L.subarray(i * 10 + 7, i * 10 + 10)) })),
        skeleton: r.skeleton,
      });
    }
  }
  assert.equal(reader.pending, 0, 'the capture ends on a whole message');
  return out;
}

const forCompare = (sk) => ({ ...sk, joints: sk.joints.map((j) => j.node) });

test('live capture: WELCOME, the subscribe replies, one SKELETON per avatar, then every POSE', () => {
  const msgs = decodeCapture(1);
  assert.equal(msgs[0].kind, 'welcome');
  assert.equal(msgs[0].tickHz, 30);
  const replies = msgs.filter((m) => m.kind === 'reply').map((m) => m.json);
  assert.deepEqual(replies.map((j) => [j.type, j.id]), [1, 2, 3, 4, 5].map((id) => ['subscribed', id]));
  assert.deepEqual(msgs.filter((m) => m.kind === 'skeleton').map((m) => m.skeleton.avatarName), ['demo-0', 'demo-1']);
  const poses = msgs.filter((m) => m.kind === 'pose');
  assert.equal(poses.length, REF.frames.length);
  poses.forEach((p, k) => {
    const want = REF.frames[k], h = p.header;
    assert.deepEqual(
      { avatar: h.avatarId, sequence: h.sequence, tick: h.tick, clip: h.clip, encoding: ENCODING_NAMES[h.encoding], space: SPACE_NAMES[h.space], sampleTime: h.sampleTime },
      { avatar: want.avatar, sequence: want.sequence, tick: want.tick, clip: want.clip, encoding: want.encoding, space: want.space, sampleTime: want.sampleTime },
      `POSE ${k}`);
  });
  assert.deepEqual([...new Set(REF.frames.map((f) => `${f.encoding} ${f.space}`))],
    ['TRS_Q local', 'TRS_F32 local', 'MAT43_F32 local', 'MAT43_F32 model', 'MAT43_F32 palette'], 'the capture has every encoding and space');
});

test('live capture: every frame agrees with sample of the file within its encoding\'s stated error', () => {
  const poses = decodeCapture(7).filter((m) => m.kind === 'pose');
  poses.forEach((p, k) => {
    const want = REF.frames[k];
    const what = `POSE ${k} (avatar ${want.avatar}, ${want.encoding} ${want.space}, t ${want.sampleTime})`;
    const r = want.encoding === 'TRS_Q'
      ? compareTrsQ({ ...p, skeleton: forCompare(p.skeleton) }, { trs: want.trs }, { matrices: want.model }, REF.joints, GLTF)
      : compareExact(p.world, { matrices: want.model }, REF.joints);
    assert.ok(!r.error, `${what}: ${r.error}`);
  });
});

test('live capture: the TRS_Q bound is tight enough to see a frame one tick off', () => {
  // Against the reference of the avatar's next frame (1/30 s later in the walk), a decoded
  // frame must fail: otherwise the bounds above would pass anything.
  const poses = decodeCapture(3).filter((m) => m.kind === 'pose');
  const trsq = poses.map((p, k) => [p, REF.frames[k]]).filter(([, w]) => w.encoding === 'TRS_Q');
  const [p, want] = trsq[0];
  const later = REF.frames.find((f) => f.avatar === want.avatar && f.sequence === want.sequence + 1);
  const r = compareTrsQ({ ...p, skeleton: forCompare(p.skeleton) }, { trs: later.trs ?? want.trs }, { matrices: later.model }, REF.joints, GLTF);
  assert.ok(r.error, 'a frame compared with the next one must be out of bounds');
});
