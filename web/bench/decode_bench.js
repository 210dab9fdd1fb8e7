// node web/bench/decode_bench.js [seconds-per-case]
//
// POSE decode cost per joint for TRS_Q local frames, through the public StreamDecoder.handle().
// Frames are built by web/bench/encoder.js (written from PROTOCOL.md §6, independent of the
// C++ encoder) for two rigs:
//   22 joints: a humanoid-shaped tree (helper root + 22 joints = 23 nodes), R = 15, B = 16
//   64 joints: 64 joints under a helper root (65 nodes)
// and two contents each:
//   rot      rotation on every node, translation at rest, scale 1 (the demo walk's shape)
//   full     rotation, translation and scale on every node (TRS_Q's worst case, §8)
// 64 different frames per case are decoded in turn. "decode" fills the locals only
// ({rebuild: false}); "+model" also rebuilds world matrices and the palette (§10).
// ns/joint = wall time / (frames × joint_count), best of 7 rounds (median beside it);
// cpu_ns/joint the same with this process's CPU time. The target is ≤ 100 ns/joint.
// heap_KiB: heapUsed growth over the timed rounds (≈ 0: a frame allocates nothing; GC noise
// can make it negative).
import { StreamDecoder, MSG } from '../posecast.js';
import { skeletonBody, poseTrsQBody } from './encoder.js';

const seconds = Number(process.argv[2] ?? 0.5);

let seed = 1;
const rnd = () => (seed = (Math.imul(seed, 1664525) + 1013904223) >>> 0) / 2 ** 32;
function randomQuat() {
  const q = [rnd() - 0.5, rnd() - 0.5, rnd() - 0.5, rnd() - 0.5];
  const n = Math.hypot(...q); return q.map((x) => x / n);
}

function rig(joints) {
  const nodes = [{ parent: -1, gltfNode: 0, joint: -1, name: 'root', translation: [0, 0, 0], rotation: [0, 0, 0, 1], scale: [1, 1, 1] }];
  const jl = [];
  for (let j = 0; j < joints; j++) {
    // Chains of five joints off the first joint (node 1), like limbs off a pelvis.
    const parent = j === 0 ? 0 : (j - 1) % 5 === 0 ? 1 : j;
    nodes.push({ parent, gltfNode: j + 1, joint: j, name: `j${j}`, translation: [0, 0.1, 0.02],
      rotation: [0, 0, 0, 1], scale: [1, 1, 1] });
    jl.push({ node: j + 1, inverseBind: [1, 0, 0, 0, 1, 0, 0, 0, 1, 0, -0.1 * (j + 1), 0] });
  }
  return { avatarId: 7, avatarName: 'bench', source: 'bench.glb', skinName: 'skin', nodes, joints: jl,
    clips: [{ index: 0, name: 'walk', duration: 1 }], rotationBits: 15, translationBits: 16,
    translationMin: [-1, -1, -1], translationMax: [1, 1, 1] };
}

function frames(sk, full) {
  const out = [];
  for (let f = 0; f < 64; f++) {
    const entries = sk.nodes.map((n) => ({
      t: full ? [rnd() * 2 - 1, rnd() * 2 - 1, rnd() * 2 - 1] : n.translation,
      r: randomQuat(),
      s: full ? [0.5 + rnd(), 0.5 + rnd(), 0.5 + rnd()] : [1, 1, 1],
    }));
    out.push(poseTrsQBody({ avatarId: 7, sequence: f, tick: f, sampleTime: f / 64 }, sk, entries));
  }
  return out;
}

function run(joints, full, rebuild) {
  const sk = rig(joints);
  const d = new StreamDecoder({ rebuild });
  const r = d.handle(MSG.SKELETON, skeletonBody(sk));
  if (r.kind !== 'skeleton') throw new Error(JSON.stringify(r));
  const fs = frames(sk, full);
  const payload = fs.reduce((n, b) => n + b.length - 28, 0) / fs.length;
  for (let i = 0; i < 20000; i++) { const p = d.handle(MSG.POSE, fs[i & 63]); if (p.kind !== 'pose') throw new Error(JSON.stringify(p)); }
  // Rounds of seconds/ROUNDS each; the best round is reported (on a busy machine the best is
  // the closest to the code's own cost), with the median beside it.
  const ROUNDS = 7, budget = BigInt(Math.round(seconds / ROUNDS * 1e9));
  const wall = [], cpuT = [];
  let n = 0;
  const heap0 = process.memoryUsage().heapUsed;
  for (let round = 0; round < ROUNDS; round++) {
    let k = 0;
    const cpu0 = process.cpuUsage(), t0 = process.hrtime.bigint();
    let t1 = t0;
    while (t1 - t0 < budget) {
      for (let i = 0; i < 1024; i++) d.handle(MSG.POSE, fs[i & 63]);
      k += 1024; t1 = process.hrtime.bigint();
    }
    const cpu = process.cpuUsage(cpu0);
    wall.push(Number(t1 - t0) / k); cpuT.push((cpu.user + cpu.system) * 1000 / k);
    n += k;
  }
  const heap = process.memoryUsage().heapUsed - heap0;
  wall.sort((a, b) => a - b); cpuT.sort((a, b) => a - b);
  const ns = wall[0], med = wall[ROUNDS >> 1], cpuNs = cpuT[0];
  return { joints, nodes: sk.nodes.length, content: full ? 'full' : 'rot', mode: rebuild ? '+model' : 'decode',
    payload: payload.toFixed(1), nsFrame: ns.toFixed(0), nsJoint: (ns / joints).toFixed(1),
    medJoint: (med / joints).toFixed(1), cpuJoint: (cpuNs / joints).toFixed(1), frames: n,
    heapKiB: (heap / 1024).toFixed(0) };
}

console.log(`node ${process.version}, ${seconds} s per case`);
console.log('joints nodes content mode    payload_B  ns/frame  ns/joint  (median)  cpu_ns/joint   frames  heap_KiB');
for (const joints of [22, 64]) {
  for (const full of [false, true]) {
    for (const rebuild of [false, true]) {
      const r = run(joints, full, rebuild);
      console.log(`${String(r.joints).padStart(6)} ${String(r.nodes).padStart(5)} ${r.content.padEnd(7)} ${r.mode.padEnd(7)} ` +
        `${r.payload.padStart(9)} ${r.nsFrame.padStart(9)} ${r.nsJoint.padStart(9)} ${r.medJoint.padStart(9)} ${r.cpuJoint.padStart(13)} ` +
        `${String(r.frames).padStart(8)} ${r.heapKiB.padStart(9)}`);
    }
  }
}
