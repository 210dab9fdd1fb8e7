// Records a live server's stream for web/test/live_capture.test.js, which runs server-free:
//   node web/browser-test/capture_live.mjs SERVER_BIN CLIENT_BIN web/test/fixtures
// starts `SERVER_BIN --port 0 --http-port off --demo 2 --quiet`, connects over TCP, sends
// HELLO and then subscribes in turn to every encoding and space (TRS_Q local, TRS_F32 local,
// MAT43_F32 local, model, palette), taking two frames per avatar of each, and writes
//   live_demo.bin   every byte the server sent, as it came (framing headers included)
//   live_demo.json  per POSE in the stream, its header as read here from the bytes
//                   (PROTOCOL.md §6 offsets, without posecast.js) and `CLIENT_BIN sample` of
//                   the demo avatar at its clip and sample time: model-space matrices, and
//                   local TRS for TRS_Q frames
//   demo.glb        `CLIENT_BIN make-avatar`, the file the server's demo avatars are
// A capture with a sequence gap (a frame the server dropped) is refused: run it again.
// Exit 0 written, 2 on any error.
import { spawn, execFileSync } from 'node:child_process';
import { connect } from 'node:net';
import { writeFileSync, readFileSync } from 'node:fs';
import { join, basename } from 'node:path';

const [serverBin, clientBin, outDir] = process.argv.slice(2);
if (!serverBin || !clientBin || !outDir) { console.error('usage: node capture_live.mjs SERVER_BIN CLIENT_BIN OUT_DIR'); process.exit(2); }
const SUBSCRIPTIONS = [['TRS_Q', 'local'], ['TRS_F32', 'local'], ['MAT43_F32', 'local'], ['MAT43_F32', 'model'], ['MAT43_F32', 'palette']];
const FRAMES_EACH = 2, AVATARS = 2;
const ENCODINGS = ['', 'MAT43_F32', 'TRS_F32', 'TRS_Q'], SPACES = ['local', 'model', 'palette'];

function die(message) { console.error(`capture_live: ${message}`); if (server) server.kill('SIGKILL'); process.exit(2); }
setTimeout(() => die('not done in 20 s'), 20000).unref();

function message(type, body) {
  const m = Buffer.alloc(8 + body.length);
  m.writeUInt32LE(body.length, 0); m.writeUInt16LE(type, 4); body.copy(m, 8);
  return m;
}
const hello = () => { const name = Buffer.from('capture'); const b = Buffer.alloc(9 + name.length); b.writeUInt32LE(0x54534350, 0); b.writeUInt16LE(1, 4); b.writeUInt16LE(1, 6); b[8] = name.length; name.copy(b, 9); return message(1, b); };
const control = (obj) => message(3, Buffer.from(JSON.stringify(obj)));

const glbFile = join(outDir, 'demo.glb');
execFileSync(clientBin, ['make-avatar', glbFile], { stdio: 'ignore' });

const server = spawn(serverBin, ['--port', '0', '--http-port', 'off', '--demo', String(AVATARS), '--quiet'], { stdio: ['ignore', 'pipe', 'inherit'] });
const port = await new Promise((resolve) => {
  let out = '';
  server.stdout.on('data', (c) => { out += c; const m = /^listening on \S+:(\d+)$/m.exec(out); if (m) resolve(Number(m[1])); });
  server.on('exit', (code) => die(`${serverBin} exited (${code})`));
});

const chunks = [], poses = [];
let pending = Buffer.alloc(0), step = -1, counted = new Map();
const sock = connect(port, '127.0.0.1');
sock.on('error', (e) => die(e.message));
function next() {
  step++;
  counted = new Map();
  if (step === SUBSCRIPTIONS.length) { sock.end(); return; }
  const [encoding, space] = SUBSCRIPTIONS[step];
  sock.write(control({ type: 'subscribe', id: step + 1, encoding, space }));
}
await new Promise((resolve) => {
  sock.on('connect', () => sock.write(hello()));
  sock.on('close', resolve);
  sock.on('data', (c) => {
    if (step === SUBSCRIPTIONS.length) return; // after the last frame wanted: not recorded
    chunks.push(c);
    pending = Buffer.concat([pending, c]);
    while (pending.length >= 8 && pending.length >= 8 + pending.readUInt32LE(0)) {
      const len = pending.readUInt32LE(0), type = pending.readUInt16LE(4), body = pending.subarray(8, 8 + len);
      pending = pending.subarray(8 + len);
      if (type === 2) next(); // WELCOME: the first subscribe
      else if (type === 3 && JSON.parse(body.toString()).type === 'error') die(`error reply ${body}`);
      else if (type === 5) {
        const pose = {
          avatar: body.readUInt32LE(0), sequence: body.readUInt32LE(4), tick: Number(body.readBigUInt64LE(8)),
          clip: body.readUInt16LE(16), encoding: ENCODINGS[body[18]], space: SPACES[body[19]], sampleTime: body.readFloatLE(20),
        };
        poses.push(pose);
        const [encoding, space] = SUBSCRIPTIONS[step];
        if (pose.encoding === encoding && pose.space === space) counted.set(pose.avatar, (counted.get(pose.avatar) || 0) + 1);
        if (counted.size === AVATARS && [...counted.values()].every((n) => n >= FRAMES_EACH)) {
          next();
          if (step === SUBSCRIPTIONS.length) {
            // The record ends with this message: what followed it in the chunk is cut off.
            if (pending.length) chunks.push(chunks.pop().subarray(0, c.length - pending.length));
            break;
          }
        }
      }
    }
  });
});
server.kill('SIGTERM');

const last = new Map();
for (const p of poses) {
  if (last.has(p.avatar) && ((p.sequence - last.get(p.avatar)) >>> 0) !== 1) die(`avatar ${p.avatar}: sequence ${last.get(p.avatar)} then ${p.sequence}: a gap, capture again`);
  last.set(p.avatar, p.sequence);
}

function sample(clip, time, space) {
  return JSON.parse(execFileSync(clientBin, ['sample', glbFile, '--clip', String(clip), '--times', String(time), '--space', space]).toString());
}
const frames = poses.map((p) => {
  const model = sample(p.clip, p.sampleTime, 'model');
  const f = { ...p, model: model.frames[0].matrices };
  if (p.encoding === 'TRS_Q') f.trs = sample(p.clip, p.sampleTime, 'local').frames[0].trs;
  return f;
});
const joints = sample(0, 0, 'model').joints;
writeFileSync(join(outDir, 'live_demo.bin'), Buffer.concat(chunks));
writeFileSync(join(outDir, 'live_demo.json'), `${JSON.stringify({
  captured: `${basename(serverBin)} --demo ${AVATARS}, ${SUBSCRIPTIONS.map((s) => s.join(' ')).join(', ')}`, joints, frames,
})}\n`);
console.error(`capture_live: ${poses.length} frames, ${readFileSync(join(outDir, 'live_demo.bin')).length} bytes, in ${outDir}`);
process.exit(0);
