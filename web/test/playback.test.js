// node --test web/test/
// playback.js: the render clock, the jitter buffer and the stream figures, against closed
// forms (a constant latency, a constant angular speed) and hand-counted sequences.
import { test } from 'node:test';
import assert from 'node:assert/strict';
import { RenderClock, PoseBuffer, SAMPLED, StreamStats } from '../playback.js';

/** A deterministic uniform [0, 1) (LCG), so a failure reproduces. */
function lcg(seed) {
  return () => { seed = (seed * 1103515245 + 12345) % 2147483648; return seed / 2147483648; };
}

test('RenderClock: constant latency, no jitter: shows tick (now − latency)/period − 2', () => {
  const c = new RenderClock({ tickHz: 30 });
  const P = 1000 / 30;
  assert.equal(c.tickAt(0), null, 'nothing before the first frame');
  for (let k = 100; k < 130; k++) c.observe(k, k * P + 50);
  for (const now of [130 * P + 50, 131.5 * P + 50, 140 * P + 50]) {
    assert.ok(Math.abs(c.tickAt(now) - ((now - 50) / P - 2)) < 1e-9, `now ${now}`);
  }
});

test('RenderClock: the offset is the lower envelope of the arrivals (the quickest frame)', () => {
  const P = 1000 / 30, rand = lcg(3);
  const c = new RenderClock({ tickHz: 30, driftPpm: 0 });
  let quickest = Infinity;
  for (let k = 0; k < 300; k++) {
    const late = 20 + 15 * rand();
    quickest = Math.min(quickest, late);
    c.observe(k, k * P + late);
  }
  assert.ok(Math.abs(c.offsetMs - quickest) < 1e-9);
});

test('RenderClock: a quicker path is taken in at most 5 % of real time, never as a jump', () => {
  const P = 1000 / 30;
  const c = new RenderClock({ tickHz: 30 });
  let k = 0, now = 0;
  for (; k < 60; k++) c.observe(k, k * P + 50);
  now = k * P + 50;
  let last = c.tickAt(now);
  for (; k < 120; k++) c.observe(k, k * P + 44); // 6 ms quicker from here: 0.18 ticks
  const frameMs = 1000 / 60;
  for (let f = 0; f < 120; f++) {
    now += frameMs;
    const r = c.tickAt(now), step = r - last;
    assert.ok(step >= 0.95 * frameMs / P - 1e-9 && step <= 1.05 * frameMs / P + 1e-9, `frame ${f}: step ${step}`);
    last = r;
  }
  assert.ok(Math.abs(last - ((now - 44) / P - 2)) < 1e-9, 'converged on the new offset');
});

test('RenderClock: an error over snapTicks (a long stall) snaps instead of slewing', () => {
  const P = 1000 / 30;
  const c = new RenderClock({ tickHz: 30, snapTicks: 8 });
  c.observe(0, 50);
  c.tickAt(1000);
  c.observe(100, 100 * P + 10); // 40 ms quicker than before: 1.2 ticks, slewed
  assert.ok(Math.abs(c.tickAt(1100) - ((1100 - 50) / P - 2 + 0.05 * 100 / P)) < 1e-9);
  c.observe(200, 200 * P - 1000); // a second quicker: 30 ticks, snapped
  assert.ok(Math.abs(c.tickAt(1200) - ((1200 + 1000) / P - 2)) < 1e-9);
});

/** A one-node pose: translation x = value, rotation about Z by `angle` rad. */
function pose(value, angle = 0) {
  return Float32Array.from([value, 0, 0, 0, 0, Math.sin(angle / 2), Math.cos(angle / 2), 1, 1, 1]);
}

test('PoseBuffer: interpolates between the frames around the render tick, holds at the ends', () => {
  const b = new PoseBuffer(1), out = new Float32Array(10);
  assert.equal(b.sample(5, out), SAMPLED.EMPTY);
  b.push(10, pose(10)); b.push(11, pose(11)); b.push(13, pose(13)); // tick 12 was dropped
  assert.equal(b.newestTick, 13);
  assert.equal(b.sample(10.25, out), SAMPLED.INTERPOLATED); assert.ok(Math.abs(out[0] - 10.25) < 1e-6);
  assert.equal(b.sample(12, out), SAMPLED.INTERPOLATED); assert.ok(Math.abs(out[0] - 12) < 1e-6, 'across the gap');
  assert.equal(b.sample(13, out), SAMPLED.HELD_NEWEST); assert.equal(out[0], 13);
  assert.equal(b.sample(20, out), SAMPLED.HELD_NEWEST); assert.equal(out[0], 13);
  assert.equal(b.sample(9, out), SAMPLED.HELD_OLDEST); assert.equal(out[0], 10);
});

test('PoseBuffer: keeps the last `capacity` frames; a tick going back restarts it', () => {
  const b = new PoseBuffer(1, { capacity: 4 }), out = new Float32Array(10);
  for (let k = 0; k < 10; k++) b.push(k, pose(k));
  assert.equal(b.sample(5.5, out), SAMPLED.HELD_OLDEST, 'ticks 6..9 kept'); assert.equal(out[0], 6);
  assert.equal(b.sample(8.5, out), SAMPLED.INTERPOLATED); assert.ok(Math.abs(out[0] - 8.5) < 1e-6);
  b.push(3, pose(103)); // a new server numbers ticks afresh
  assert.equal(b.newestTick, 3);
  assert.equal(b.sample(8.5, out), SAMPLED.HELD_NEWEST); assert.equal(out[0], 103);
  b.push(3, pose(203)); // the same tick again: also a restart, the newer frame wins
  assert.equal(b.sample(2, out), SAMPLED.HELD_OLDEST); assert.equal(out[0], 203);
});

test('24 Hz with arrival jitter, drawn at 60 fps: every drawn frame interpolated and on the true motion', () => {
  // A joint turning at 30°/s, streamed at 24 Hz; each frame is 20…32 ms late (random), well
  // inside the two-period (83 ms) buffer. Drawn at 60 fps the pose shown must be the true pose
  // at the render tick (slerp reproduces a constant-speed turn exactly) and advance by one
  // 60th of a second of motion per drawn frame, within the clock's 5 % slew: no holds, no jumps.
  const hz = 24, P = 1000 / hz, omega = (30 * Math.PI) / 180 / 1000; // rad per ms
  const clock = new RenderClock({ tickHz: hz }), buf = new PoseBuffer(1), out = new Float32Array(10);
  const rand = lcg(11);
  const arrivals = [];
  for (let k = 0; k < 24 * 6; k++) arrivals.push({ k, at: k * P + 20 + 12 * rand() });
  let next = 0, lastAngle = null;
  const frameMs = 1000 / 60;
  for (let now = 1000; now < 5000; now += frameMs) {
    for (; next < arrivals.length && arrivals[next].at <= now; next++) {
      const a = arrivals[next];
      clock.observe(a.k, a.at);
      buf.push(a.k, pose(0, omega * a.k * P));
    }
    const r = clock.tickAt(now);
    assert.equal(buf.sample(r, out), SAMPLED.INTERPOLATED, `at ${now.toFixed(1)} ms`);
    const angle = 2 * Math.atan2(out[5], out[6]);
    assert.ok(Math.abs(angle - omega * r * P) < 1e-5, `angle at render tick ${r}`);
    if (lastAngle !== null) {
      const step = (angle - lastAngle) / (omega * frameMs);
      assert.ok(step > 0.95 - 1e-4 && step < 1.05 + 1e-4, `step ${step} of a drawn frame's motion`);
    }
    lastAngle = angle;
  }
});

test('StreamStats: 30 Hz TRS_Q demo frames (183 B, PROTOCOL.md §8): 30 fps, 43.9 kbit/s, no jitter', () => {
  const P = 1000 / 30, s = new StreamStats({ periodMs: P });
  for (let k = 0; k <= 90; k++) s.frame(k * P, 1000 + k, 183);
  const r = s.snapshot(90 * P);
  assert.equal(r.frames, 91);
  assert.equal(r.dropped, 0);
  // The 2 s window ending at the last frame holds 61 frames (both ends included): 30.5 fps.
  assert.ok(Math.abs(r.fps - 61 / 2) < 1e-9, `fps ${r.fps}`);
  assert.ok(Math.abs(r.kbitPerS - 61 * 183 * 8 / 1000 / 2) < 1e-9);
  assert.ok(Math.abs(r.kbitPerS - 43.9) < 0.8, 'the §8 figure');
  assert.ok(r.jitterMeanMs < 1e-9 && r.jitterP99Ms < 1e-9, 'no jitter');
});

test('StreamStats: arrival jitter is |inter-arrival − period × step|; gaps count as drops', () => {
  const P = 40, s = new StreamStats({ periodMs: P });
  s.frame(0, 10, 100);
  s.frame(45, 11, 100);    // 5 ms late: jitter 5
  s.frame(80, 12, 100);    // 35 after it: jitter 5
  s.frame(200, 15, 100);   // step 3 (13 and 14 dropped), 120 expected: jitter 0
  s.frame(250, 16, 100);   // 50 for 40: jitter 10
  const r = s.snapshot(250);
  assert.equal(r.dropped, 2);
  assert.ok(Math.abs(r.jitterMeanMs - 20 / 4) < 1e-9);
  assert.equal(r.jitterP99Ms, 10);
});

test('StreamStats: steps of the rate divisor are no drops; the sequence wraps at 2^32', () => {
  const s = new StreamStats({ periodMs: 10, divisor: 2 });
  for (const [t, seq] of [[0, 0xfffffffc], [20, 0xfffffffe], [40, 0], [60, 2], [120, 8]]) s.frame(t, seq, 1);
  // 2 → 8 is a step of 6 with divisor 2: frames 4 and 6 dropped.
  assert.equal(s.snapshot(120).dropped, 2);
  s.setCadence(10, 1); // re-subscribed: the next frame starts a new run, no drop, no jitter
  s.frame(500, 100, 1);
  const r = s.snapshot(500);
  assert.equal(r.dropped, 2);
  assert.equal(r.frames, 6);
});
