// playback.js: smooth playback of a posecast stream, independent of the browser (node --test
// runs it): the render clock, the per avatar jitter buffer, and the per avatar stream figures.
//
// Time: arrival and render times are milliseconds on one local monotonic clock
// (performance.now() in the viewer); server time is the POSE's tick (PROTOCOL.md §6: grows by
// one every period, the tick rate is in WELCOME), so tick·period is the server's clock.
//
// The render clock shows the pose of server tick r(now) = (now − offset)/period − delay:
//   offset  the lower envelope of (arrival − tick·period) over the frames seen, i.e. the
//           server-to-local clock offset plus the smallest transport delay. A frame cannot
//           come sooner than that, so each later one can only be as late or later; the
//           envelope may rise by `driftPpm` of elapsed time to follow a local clock that runs
//           slower than the server's.
//   delay   the jitter buffer, in ticks: frames up to `delay` periods later than the
//           quickest one still arrive before they are shown.
// r is slewed rather than set, at most `slew` (5 %) faster or slower than real time, so a
// change of the offset estimate never makes the avatars jump; only a change of more than
// `snapTicks` (a new server, a long stall) snaps it.

import { interpolateTRS } from './pose_math.js';

export class RenderClock {
  constructor({ tickHz, delayTicks = 2, driftPpm = 2000, slew = 0.05, snapTicks = 8 }) {
    this.periodMs = 1000 / tickHz;
    this.delayTicks = delayTicks;
    this.drift = driftPpm * 1e-6;
    this.slew = slew;
    this.snapTicks = snapTicks;
    this.offsetMs = null;
    this.lastArrivalMs = 0;
    this.renderTick = null;
    this.renderAtMs = 0;
  }

  /** A frame of server tick `tick` arrived at `arrivalMs`. */
  observe(tick, arrivalMs) {
    const d = arrivalMs - tick * this.periodMs;
    if (this.offsetMs === null) this.offsetMs = d;
    else this.offsetMs = Math.min(d, this.offsetMs + this.drift * (arrivalMs - this.lastArrivalMs));
    this.lastArrivalMs = arrivalMs;
  }

  /** The server tick (fractional) to show at `nowMs`, or null before the first frame. */
  tickAt(nowMs) {
    if (this.offsetMs === null) return null;
    const target = (nowMs - this.offsetMs) / this.periodMs - this.delayTicks;
    if (this.renderTick === null) return this._snap(target, nowMs);
    const advance = Math.max(0, nowMs - this.renderAtMs) / this.periodMs;
    const free = this.renderTick + advance;
    const error = target - free;
    if (Math.abs(error) > this.snapTicks) return this._snap(target, nowMs);
    const limit = this.slew * advance;
    this.renderTick = free + Math.max(-limit, Math.min(limit, error));
    this.renderAtMs = nowMs;
    return this.renderTick;
  }

  _snap(target, nowMs) { this.renderTick = target; this.renderAtMs = nowMs; return target; }
}

/** What PoseBuffer.sample did. */
export const SAMPLED = Object.freeze({
  EMPTY: 'empty',               // no frame yet: `out` untouched
  INTERPOLATED: 'interpolated', // between the two frames around the render tick
  HELD_OLDEST: 'held_oldest',   // the render tick is before every buffered frame
  HELD_NEWEST: 'held_newest',   // after the newest frame: the stream is late (an underflow)
});

/**
 * The jitter buffer of one avatar: the last `capacity` frames (per node local TRS, 10 floats
 * each) with their ticks, in preallocated slots; sample() interpolates the pose at a render
 * tick between the frames before and after it, per node (translation and scale lerped,
 * rotation slerped: pose_math.interpolateTRS).
 */
export class PoseBuffer {
  constructor(nodeCount, { capacity = 16 } = {}) {
    this.nodeCount = nodeCount;
    this.stride = nodeCount * 10;
    this.capacity = capacity;
    this.slots = new Float32Array(capacity * this.stride);
    this.ticks = new Float64Array(capacity);
    this.count = 0;
    this.head = 0; // slot of the next push
  }

  /**
   * Copies `locals` (Float32Array(10·nodes)) in as the frame of `tick`. A tick not after the
   * newest one (a new server numbering ticks afresh) restarts the buffer with this frame.
   */
  push(tick, locals) {
    if (this.count > 0 && !(tick > this.ticks[(this.head + this.capacity - 1) % this.capacity])) this.count = 0;
    this.slots.set(locals, this.head * this.stride);
    this.ticks[this.head] = tick;
    this.head = (this.head + 1) % this.capacity;
    if (this.count < this.capacity) this.count++;
  }

  get newestTick() { return this.count ? this.ticks[(this.head + this.capacity - 1) % this.capacity] : null; }

  /** Writes the pose at `renderTick` into `out` (Float32Array(10·nodes)); returns a SAMPLED value. */
  sample(renderTick, out) {
    if (this.count === 0) return SAMPLED.EMPTY;
    const cap = this.capacity;
    let newer = (this.head + cap - 1) % cap; // walk from the newest frame back
    if (renderTick >= this.ticks[newer]) { this._copy(out, newer); return SAMPLED.HELD_NEWEST; }
    for (let k = 1; k < this.count; k++) {
      const older = (newer + cap - 1) % cap;
      if (renderTick >= this.ticks[older]) {
        const u = (renderTick - this.ticks[older]) / (this.ticks[newer] - this.ticks[older]);
        const a = older * this.stride, b = newer * this.stride;
        for (let i = 0; i < this.nodeCount; i++) interpolateTRS(out, i * 10, this.slots, a + i * 10, this.slots, b + i * 10, u);
        return SAMPLED.INTERPOLATED;
      }
      newer = older;
    }
    this._copy(out, newer);
    return SAMPLED.HELD_OLDEST;
  }

  _copy(out, slot) { out.set(this.slots.subarray(slot * this.stride, (slot + 1) * this.stride)); }
}

/**
 * Figures of one avatar's stream over a sliding window (default 2 s): frames per second,
 * arrival jitter (CONVENTIONS.md §10: |inter-arrival − period × step|, where step is the
 * sequence step, the rate divisor unless frames were dropped), kbit/s of POSE messages
 * (framing header included), and dropped frames (sequence steps larger than the divisor;
 * PROTOCOL.md §6), counted since the start.
 */
export class StreamStats {
  constructor({ periodMs, divisor = 1, windowMs = 2000, capacity = 2048 }) {
    this.periodMs = periodMs;
    this.divisor = divisor;
    this.windowMs = windowMs;
    this.capacity = capacity;
    this.arrival = new Float64Array(capacity);
    this.jitter = new Float64Array(capacity); // NaN: no previous frame to measure against
    this.bytes = new Float64Array(capacity);
    this.sorted = new Float64Array(capacity);
    this.count = 0;
    this.head = 0;
    this.firstMs = null;
    this.lastSequence = null;
    this.lastArrivalMs = 0;
    this.frames = 0;
    this.dropped = 0;
  }

  /** A new subscription cadence: the next frame starts a new sequence run. */
  setCadence(periodMs, divisor) { this.periodMs = periodMs; this.divisor = divisor; this.lastSequence = null; }

  /** A POSE of `sequence` and `bytes` (whole message) arrived at `arrivalMs`. */
  frame(arrivalMs, sequence, bytes) {
    let jitter = NaN;
    if (this.lastSequence !== null) {
      const step = (sequence - this.lastSequence) >>> 0;
      if (step !== 0 && step < 0x80000000) {
        if (step > this.divisor) this.dropped += Math.ceil(step / this.divisor) - 1;
        jitter = Math.abs(arrivalMs - this.lastArrivalMs - this.periodMs * step);
      }
    }
    if (this.firstMs === null) this.firstMs = arrivalMs;
    this.lastSequence = sequence;
    this.lastArrivalMs = arrivalMs;
    this.frames++;
    this.arrival[this.head] = arrivalMs; this.jitter[this.head] = jitter; this.bytes[this.head] = bytes;
    this.head = (this.head + 1) % this.capacity;
    if (this.count < this.capacity) this.count++;
  }

  /** {frames, dropped, fps, kbitPerS, jitterMeanMs, jitterP99Ms} over the window ending at nowMs. */
  snapshot(nowMs) {
    const span = this.firstMs === null ? 0 : Math.min(this.windowMs, nowMs - this.firstMs);
    let n = 0, bytes = 0, js = 0;
    for (let k = 0; k < this.count; k++) {
      const i = (this.head + this.capacity - 1 - k) % this.capacity;
      if (this.arrival[i] < nowMs - this.windowMs) break;
      n++; bytes += this.bytes[i];
      if (this.jitter[i] === this.jitter[i]) this.sorted[js++] = this.jitter[i];
    }
    const jit = this.sorted.subarray(0, js).sort();
    let mean = 0;
    for (let k = 0; k < js; k++) mean += jit[k];
    const seconds = span / 1000;
    return {
      frames: this.frames,
      dropped: this.dropped,
      fps: seconds > 0 ? n / seconds : 0,
      kbitPerS: seconds > 0 ? bytes * 8 / 1000 / seconds : 0,
      jitterMeanMs: js ? mean / js : 0,
      jitterP99Ms: js ? jit[Math.min(js - 1, Math.ceil(0.99 * js) - 1)] : 0,
    };
  }
}
