// viewer.js: the browser viewer posecast-server serves at GET / (web/index.html).
//
// It lists the avatars (GET avatars, every page), opens the WebSocket at /stream (one binary
// message = one protocol message, framing header included), sends HELLO and, after WELCOME,
// subscribes to every avatar in the encoding, space and rate divisor the panel selects
// (TRS_Q, local, every tick by default; a change subscribes again, which the server takes as
// a replacement). Each avatar's skinned mesh comes from GET avatars/NAME.glb through three's
// GLTFLoader (one load per URL), is laid out on a grid and is driven by the streamed poses,
// with three's SkeletonHelper drawn over it. Poses go through a jitter buffer two frame
// periods deep and are interpolated at a render clock derived from the POSE ticks and their
// arrival times (playback.js), so a 24 Hz stream moves fluidly at the display's rate.
// Every 2 s it asks the server for `stats` over the same WebSocket; the panel shows those and
// per avatar fps, arrival jitter, kbit/s and dropped frames (sequence gaps).
//
// window.posecast, for tests and the curious (read it, do not write it):
//   ready          true once the avatar list is in, the subscription is confirmed and every
//                  listed avatar's mesh is loaded and bound to its SKELETON
//   errors         [string]: everything that went wrong (each also a console.error); empty
//                  in normal operation
//   connected      the WebSocket is open and WELCOME came
//   welcome        {version, tickHz, serverName} of the current connection, or null
//   subscription   {encoding, space, rateDivisor} of the last subscribe sent
//   serverStats    the last `stats` reply (PROTOCOL.md §7), or null
//   avatars        {NAME: {
//     id, framesDecoded, meshLoaded,
//     draws, lateDraws  frames drawn, and how many of them found the jitter buffer empty
//                  (the render clock past the newest frame: the pose held, not moving)
//     stats        {frames, dropped, fps, kbitPerS, jitterMeanMs, jitterP99Ms} (refreshed
//                  twice a second)
//     skeleton     {nodes: [{name, parent, joint, gltfNode}], joints: [node index],
//                  clips: [{index, name, duration}], rotationBits, translationBits,
//                  translationMin, translationMax} (from the SKELETON)
//     lastFrame    the newest decoded POSE, as decoded, not interpolated: {sequence, tick,
//                  clip, sampleTime, encoding ('TRS_Q'…), space ('local'…),
//                  world: Float32Array(16·joints), each joint's world matrix, skin order,
//                  glTF column-major (rebuilt from local frames, inverse-bind-multiplied
//                  back from palette frames),
//                  local: [{t, r, s}] per SKELETON node: decoded TRS for TRS encodings,
//                  decomposed for MAT43_F32 local, and for model or palette frames the
//                  locals rebuilt from the joints' world matrices with helpers at rest}
//   }}
// Arrays in lastFrame are overwritten in place by the next frame; `local` is built on read.

import * as THREE from 'three';
import { GLTFLoader } from 'three/addons/loaders/GLTFLoader.js';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { clone as cloneSkinned } from 'three/addons/utils/SkeletonUtils.js';
import { StreamDecoder, encodeHello, encodeControl, isError, ENCODING_NAMES, SPACE_NAMES } from './posecast.js';
import { PoseAdapter, worldTRS } from './pose_math.js';
import { RenderClock, PoseBuffer, StreamStats, SAMPLED } from './playback.js';

const STATS_REQUEST_MS = 2000;
const PANEL_REFRESH_MS = 500;
const GRID_SPACING_M = 2;
const JITTER_BUFFER_FRAMES = 2;
const RECONNECT_MIN_MS = 500, RECONNECT_MAX_MS = 5000;

const state = {
  ready: false, errors: [], connected: false, welcome: null,
  subscription: { encoding: 'TRS_Q', space: 'local', rateDivisor: 1 },
  serverStats: null, avatars: {},
};
window.posecast = state;

function report(message) {
  state.errors.push(message);
  console.error(`posecast: ${message}`);
  setStatus(message);
}

const $ = (id) => document.getElementById(id);
function setStatus(text) { $('status').textContent = text; }

// ---------------------------------------------------------------------------------------
// The scene.

const canvas = $('scene');
const renderer = new THREE.WebGLRenderer({ canvas, antialias: true });
renderer.setPixelRatio(window.devicePixelRatio);
const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b1f27);
scene.add(new THREE.HemisphereLight(0xdde6f5, 0x3b3630, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 2.0);
sun.position.set(3, 6, 4);
scene.add(sun);
const camera = new THREE.PerspectiveCamera(40, 1, 0.05, 500);
const controls = new OrbitControls(camera, canvas);
let floor = null;

function resize() {
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (w === 0 || h === 0) return;
  renderer.setSize(w, h, false);
  camera.aspect = w / h;
  camera.updateProjectionMatrix();
}
new ResizeObserver(resize).observe(canvas);

/** Avatar k's place: rows of ⌈√n⌉ along x, rows going back along −z, centred on the origin. */
function gridPosition(k, n) {
  const cols = Math.ceil(Math.sqrt(n)), rows = Math.ceil(n / cols);
  return new THREE.Vector3((k % cols - (cols - 1) / 2) * GRID_SPACING_M, 0, (Math.floor(k / cols) - (rows - 1) / 2) * -GRID_SPACING_M);
}

/** The floor and camera framing n avatars. */
function frameGrid(n) {
  const cols = Math.ceil(Math.sqrt(Math.max(1, n))), extent = cols * GRID_SPACING_M;
  if (floor) scene.remove(floor);
  floor = new THREE.GridHelper(extent + 4, Math.round(extent + 4) * 2, 0x4c566a, 0x343b48);
  scene.add(floor);
  // From the front and above, so that the rows behind show over the rows in front.
  const distance = Math.max(5, extent * 1.7);
  camera.position.set(distance * 0.35, 1 + distance * 0.45, distance);
  controls.target.set(0, 0.85, 0);
  controls.update();
}

// ---------------------------------------------------------------------------------------
// Meshes: one GLTFLoader load per URL; each avatar shows a clone of it.

const loader = new GLTFLoader();
const modelCache = new Map(); // url -> Promise<{scene, nodeOrder}>

/**
 * Loads url once. nodeOrder[k] is the glTF node index of the k-th object in gltf.scene's
 * traversal (or -1), so the same traversal of a clone finds each node's copy.
 */
function loadModel(url) {
  let p = modelCache.get(url);
  if (!p) {
    p = loader.loadAsync(url).then((gltf) => {
      const nodeOrder = [];
      gltf.scene.traverse((o) => {
        const a = gltf.parser.associations.get(o);
        nodeOrder.push(a && a.nodes !== undefined ? a.nodes : -1);
        // glTF's default material (no material in the file) is fully metallic, which without
        // an environment map renders black: give those meshes a plain one the avatar can tint.
        if (o.isMesh) {
          const m = gltf.parser.associations.get(o.material);
          if (!m || m.materials === undefined) o.userData.posecastDefaultMaterial = true;
        }
      });
      return { scene: gltf.scene, nodeOrder };
    });
    modelCache.set(url, p);
  }
  return p;
}

function instantiate(model, tint) {
  const root = cloneSkinned(model.scene);
  const nodes = new Map();
  let k = 0;
  root.traverse((o) => {
    const index = model.nodeOrder[k++];
    if (index >= 0) nodes.set(index, o);
    if (o.isMesh) {
      // Skinned bounds follow the bones, not the bind pose three would cull by.
      o.frustumCulled = false;
      if (o.userData.posecastDefaultMaterial) {
        o.material = new THREE.MeshStandardMaterial({ color: tint, roughness: 0.75, metalness: 0, flatShading: true });
      }
    }
  });
  return { root, nodes };
}

// ---------------------------------------------------------------------------------------
// Avatars.

/**
 * Per avatar (by name): its grid slot, mesh, and once its SKELETON is in, the adapter, the
 * jitter buffer and the figures. `bound` is set when mesh and SKELETON are matched up.
 */
const avatars = new Map();   // name -> Avatar
const avatarsById = new Map(); // id -> Avatar, from the SKELETONs of this connection
let listedCount = 0;

class Avatar {
  constructor(name, slot) {
    this.name = name;
    this.group = new THREE.Group();
    this.group.position.copy(gridPosition(slot, Math.max(1, listedCount)));
    scene.add(this.group);
    // Root motion (PROTOCOL.md §6): the mesh stands under the frame's world transform, inside
    // the avatar's grid slot; the identity for frames without root motion.
    this.mover = new THREE.Group();
    this.group.add(this.mover);
    this.rootMoved = false;  // the newest frame was root moved: the camera follows this avatar
    this.tint = new THREE.Color().setHSL((slot * 0.13 + 0.55) % 1, 0.35, 0.62);
    this.mesh = null;        // {root, nodes: Map(glTF node -> Object3D)}
    this.helper = null;
    this.skeleton = null;
    this.adapter = null;
    this.buffer = null;
    this.stats = null;
    this.shown = null;       // Float32Array(10·nodes): the pose drawn this frame
    this.nodeObjects = null; // per SKELETON node, its Object3D in the mesh
    this.lastLocals = null;
    this.lastWorld = null;
    this.late = false;       // the last drawn frame held the newest pose: the stream is behind
    this.exposed = {
      id: null, framesDecoded: 0, meshLoaded: false, draws: 0, lateDraws: 0, stats: null, skeleton: null, lastFrame: null,
    };
    state.avatars[name] = this.exposed;
    this.load();
  }

  load() {
    loadModel(`avatars/${encodeURIComponent(this.name)}.glb`).then((model) => {
      this.mesh = instantiate(model, this.tint);
      this.mover.add(this.mesh.root);
      this.helper = new THREE.SkeletonHelper(this.mesh.root);
      this.helper.renderOrder = 1; // drawn after, and through, the mesh
      this.helper.visible = $('show-skeleton').checked;
      this.mesh.root.visible = $('show-mesh').checked;
      scene.add(this.helper);
      this.exposed.meshLoaded = true;
      this.bind();
    }, (e) => report(`avatar ${this.name}: avatars/${this.name}.glb: ${e && e.message ? e.message : e}`));
  }

  setSkeleton(skeleton, periodMs, divisor) {
    this.skeleton = skeleton;
    this.adapter = new PoseAdapter(skeleton);
    if (this.adapter.singularBind >= 0) report(`avatar ${this.name}: joint ${this.adapter.singularBind} has a singular inverse bind matrix`);
    const N = skeleton.nodes.length, J = skeleton.joints.length;
    // One entry more than the nodes: the world transform, interpolated with the pose.
    this.buffer = new PoseBuffer(N + 1);
    this.stats = new StreamStats({ periodMs, divisor });
    this.shown = new Float32Array((N + 1) * 10);
    this.framed = new Float32Array((N + 1) * 10);
    this.lastLocals = new Float32Array(N * 10);
    this.lastWorld = new Float32Array(J * 16);
    const locals = this.lastLocals;
    this.exposed.id = skeleton.avatarId;
    this.exposed.skeleton = {
      nodes: skeleton.nodes.map((n) => ({ name: n.name, parent: n.parent, joint: n.joint, gltfNode: n.gltfNode })),
      joints: skeleton.joints.map((j) => j.node),
      clips: skeleton.clips.map((c) => ({ index: c.index, name: c.name, duration: c.duration })),
      rotationBits: skeleton.rotationBits, translationBits: skeleton.translationBits,
      translationMin: Array.from(skeleton.translationMin), translationMax: Array.from(skeleton.translationMax),
    };
    this.exposed.lastFrame = {
      sequence: 0, tick: 0, clip: 0, sampleTime: 0, encoding: '', space: '', world: this.lastWorld,
      get local() {
        const out = [];
        for (let i = 0; i < N; i++) {
          const o = i * 10;
          out.push({ t: Array.from(locals.subarray(o, o + 3)), r: Array.from(locals.subarray(o + 3, o + 7)), s: Array.from(locals.subarray(o + 7, o + 10)) });
        }
        return out;
      },
    };
    this.nodeObjects = null;
    this.bind();
  }

  /** Matches the SKELETON's nodes with the mesh's objects by glTF node index. */
  bind() {
    if (!this.mesh || !this.skeleton || this.nodeObjects) return;
    const objects = [];
    for (const n of this.skeleton.nodes) {
      const o = this.mesh.nodes.get(n.gltfNode);
      if (!o) { report(`avatar ${this.name}: SKELETON node "${n.name}" (glTF node ${n.gltfNode}) is not in avatars/${this.name}.glb`); return; }
      objects.push(o);
    }
    this.nodeObjects = objects;
    checkReady();
  }

  pose(result, arrivalMs, bytes) {
    const h = result.header;
    const locals = this.adapter.locals(result);
    this.framed.set(locals);
    worldTRS(this.framed, locals.length, h.world);
    this.rootMoved = h.world !== null;
    this.buffer.push(h.tick, this.framed);
    this.stats.frame(arrivalMs, h.sequence, bytes);
    this.lastLocals.set(locals);
    this.lastWorld.set(this.adapter.jointWorld(result));
    const f = this.exposed.lastFrame;
    f.sequence = h.sequence; f.tick = h.tick; f.clip = h.clip; f.sampleTime = h.sampleTime;
    f.encoding = ENCODING_NAMES[h.encoding]; f.space = SPACE_NAMES[h.space];
    f.worldTransform = h.world ? { ...h.world } : null;
    this.exposed.framesDecoded++;
  }

  /** Draws the pose at render tick r; returns the SAMPLED outcome. */
  draw(r) {
    if (!this.nodeObjects) return SAMPLED.EMPTY;
    const s = this.buffer.sample(r, this.shown);
    if (s === SAMPLED.EMPTY) return s;
    this.exposed.draws++;
    if (s === SAMPLED.HELD_NEWEST) this.exposed.lateDraws++;
    const L = this.shown;
    for (let i = 0; i < this.nodeObjects.length; i++) {
      const o = this.nodeObjects[i], k = i * 10;
      o.position.set(L[k], L[k + 1], L[k + 2]);
      o.quaternion.set(L[k + 3], L[k + 4], L[k + 5], L[k + 6]);
      o.scale.set(L[k + 7], L[k + 8], L[k + 9]);
    }
    const w = this.nodeObjects.length * 10;
    this.mover.position.set(L[w], L[w + 1], L[w + 2]);
    this.mover.quaternion.set(L[w + 3], L[w + 4], L[w + 5], L[w + 6]);
    return s;
  }

  clipName(index) {
    if (index === 0xFFFF) return 'live';  // PROTOCOL.md §6: a live source's pose, no clip
    const c = this.skeleton && this.skeleton.clips.find((k) => k.index === index);
    return c ? (c.name || `#${index}`) : '';
  }
}

async function fetchAvatarList() {
  const list = [];
  for (let offset = 0; offset !== null;) {
    const res = await fetch(offset ? `avatars?offset=${offset}` : 'avatars');
    if (!res.ok) throw new Error(`GET avatars: HTTP ${res.status}`);
    const page = await res.json();
    if (!Array.isArray(page.avatars)) throw new Error('GET avatars: no "avatars" array');
    list.push(...page.avatars);
    offset = page.next;
  }
  return list;
}

function avatarFor(name) {
  let av = avatars.get(name);
  if (!av) { // not in the list (a scene that grew since): the grid's next place
    av = new Avatar(name, avatars.size);
    avatars.set(name, av);
  }
  return av;
}

let listed = false, subscribed = false;
function checkReady() {
  state.ready = listed && subscribed && [...avatars.values()].every((a) => a.nodeObjects !== null);
  if (state.ready) setStatus('');
}

// ---------------------------------------------------------------------------------------
// The stream.

let ws = null, decoder = null, clock = null, periodMs = 0, requestId = 0;
let reconnectMs = RECONNECT_MIN_MS;

function streamUrl() {
  const u = new URL('stream', location.href);
  u.protocol = location.protocol === 'https:' ? 'wss:' : 'ws:';
  return u.href;
}

function send(message) {
  if (isError(message)) { report(`cannot encode a request: ${message.error}`); return; }
  if (ws && ws.readyState === WebSocket.OPEN) ws.send(message);
}

function subscribe() {
  const s = state.subscription;
  subscribed = false;
  checkReady();
  send(encodeControl({ type: 'subscribe', id: ++requestId, avatars: '*', encoding: s.encoding, space: s.space, rate_divisor: s.rateDivisor }));
  if (clock) clock.delayTicks = JITTER_BUFFER_FRAMES * s.rateDivisor;
  for (const av of avatarsById.values()) av.stats.setCadence(periodMs, s.rateDivisor);
}

function connect() {
  decoder = new StreamDecoder();
  clock = null;
  avatarsById.clear();
  ws = new WebSocket(streamUrl());
  ws.binaryType = 'arraybuffer';
  const socket = ws;
  ws.onopen = () => socket.send(encodeHello('posecast-viewer'));
  ws.onmessage = (ev) => { if (socket === ws) onMessage(ev.data, performance.now()); };
  ws.onclose = (ev) => {
    if (socket !== ws) return;
    state.connected = false;
    subscribed = false;
    checkReady();
    const why = ev.reason ? `: ${ev.reason}` : '';
    showConnection(`disconnected (${ev.code}${why}); retrying in ${(reconnectMs / 1000).toFixed(1)} s`, true);
    setTimeout(connect, reconnectMs);
    reconnectMs = Math.min(RECONNECT_MAX_MS, reconnectMs * 2);
  };
}

function onMessage(data, arrivalMs) {
  const r = decoder.handleMessage(data);
  if (isError(r)) { // the stream cannot be trusted past a malformed message (PROTOCOL.md §2)
    report(`stream: ${r.error}`);
    ws.close();
    return;
  }
  switch (r.kind) {
    case 'welcome':
      reconnectMs = RECONNECT_MIN_MS;
      periodMs = 1000 / r.tickHz;
      clock = new RenderClock({ tickHz: r.tickHz, delayTicks: JITTER_BUFFER_FRAMES * state.subscription.rateDivisor });
      state.welcome = { version: r.version, tickHz: r.tickHz, serverName: r.serverName };
      state.connected = true;
      showConnection(`${r.serverName || 'server'} · protocol ${r.version} · ${r.tickHz} Hz`, false);
      subscribe();
      requestStats();
      break;
    case 'reply': onReply(r.json); break;
    case 'skeleton': {
      const av = avatarFor(r.skeleton.avatarName);
      avatarsById.set(r.avatarId, av);
      av.setSkeleton(r.skeleton, periodMs, state.subscription.rateDivisor);
      break;
    }
    case 'pose': {
      const av = avatarsById.get(r.avatarId);
      clock.observe(r.header.tick, arrivalMs);
      av.pose(r, arrivalMs, data.byteLength);
      break;
    }
    default: report(`stream: unexpected ${r.kind}`);
  }
}

function onReply(json) {
  switch (json.type) {
    case 'subscribed': subscribed = true; checkReady(); break;
    case 'stats': state.serverStats = json; break;
    case 'error': report(`server: ${json.code}: ${json.message}`); break;
    default: break; // unsubscribed, ok: nothing to do
  }
}

function requestStats() { if (state.connected) send(encodeControl({ type: 'stats', id: ++requestId })); }

// ---------------------------------------------------------------------------------------
// The panel.

function showConnection(text, down) {
  const el = $('connection');
  el.textContent = text;
  el.classList.toggle('down', down);
}

function readControls() {
  const encoding = $('encoding').value;
  const trs = encoding !== 'MAT43_F32';
  // TRS encodings carry local space only (PROTOCOL.md §4).
  for (const o of $('space').options) o.disabled = trs && o.value !== 'local';
  if (trs) $('space').value = 'local';
  state.subscription = { encoding, space: $('space').value, rateDivisor: Number($('rate-divisor').value) };
}

function setupControls() {
  readControls();
  for (const id of ['encoding', 'space', 'rate-divisor']) {
    $(id).addEventListener('change', () => { readControls(); if (state.connected) subscribe(); });
  }
  $('show-mesh').addEventListener('change', (e) => { for (const a of avatars.values()) if (a.mesh) a.mesh.root.visible = e.target.checked; });
  $('show-skeleton').addEventListener('change', (e) => { for (const a of avatars.values()) if (a.helper) a.helper.visible = e.target.checked; });
}

/** A figure for the panel: one decimal below 10, none above (so the columns stay narrow). */
const fmt = (v, digits = Math.abs(v) < 10 ? 1 : 0) => (Number.isFinite(v) ? v.toFixed(digits) : '–');

function cell(tr, text) { const td = document.createElement('td'); td.textContent = text; tr.appendChild(td); }

function refreshPanel() {
  const now = performance.now();
  const body = $('avatars').tBodies[0];
  body.replaceChildren();
  for (const av of avatars.values()) {
    const tr = document.createElement('tr');
    cell(tr, av.name);
    if (av.stats) {
      const s = av.stats.snapshot(now);
      av.exposed.stats = s;
      cell(tr, av.clipName(av.exposed.lastFrame.clip));
      cell(tr, fmt(s.fps)); cell(tr, `${fmt(s.jitterMeanMs)} / ${fmt(s.jitterP99Ms)}`);
      cell(tr, fmt(s.kbitPerS)); cell(tr, String(s.dropped));
      tr.classList.toggle('late', av.late);
    }
    body.appendChild(tr);
  }
  const st = state.serverStats, rows = [];
  const sub = state.subscription;
  rows.push(['stream', `${sub.encoding} · ${sub.space}${sub.rateDivisor > 1 ? ` · every ${sub.rateDivisor}` : ''}`]);
  if (clock) rows.push(['jitter buffer', `${fmt(clock.delayTicks * periodMs, 0)} ms`]);
  if (st) {
    rows.push(['uptime', `${fmt(st.uptime_s, 0)} s`], ['tick', `${st.tick_hz} Hz, ${st.ticks} run`],
      ['tick work p50 / p99 / max', `${st.tick_us_p50} / ${st.tick_us_p99} / ${st.tick_us_max} µs`],
      ['tick jitter p99', `${st.tick_jitter_us_p99} µs`], ['late / skipped ticks', `${st.late_ticks} / ${st.skipped_ticks}`],
      ['avatars / clients', `${st.avatars} / ${st.clients}`], ['frames/s', fmt(st.frames_per_s, 0)],
      ['sent', `${fmt(st.bytes_per_s * 8 / 1000)} kbit/s`], ['dropped frames', String(st.dropped_frames)],
      ['CPU per tick', `${fmt(st.cpu_us_per_tick, 0)} µs`], ['resident memory', `${fmt(st.rss_bytes / 1048576)} MiB`]);
  }
  const sbody = $('server').tBodies[0];
  sbody.replaceChildren();
  for (const [k, v] of rows) { const tr = document.createElement('tr'); cell(tr, k); cell(tr, v); sbody.appendChild(tr); }
}

// ---------------------------------------------------------------------------------------
// The frame loop.

// The camera follows the first avatar that walks with root motion: it and the orbit target move
// by that avatar's step, so the user keeps the angle and zoom they chose.
const followed = { avatar: null, last: new THREE.Vector3() };
function followWalker() {
  let av = followed.avatar;
  if (!av || !av.rootMoved) {
    av = [...avatarsById.values()].find((a) => a.rootMoved && a.nodeObjects) || null;
    followed.avatar = av;
    if (av) followed.last.copy(av.mover.position);
    return;
  }
  const step = av.mover.position.clone().sub(followed.last);
  followed.last.copy(av.mover.position);
  camera.position.add(step);
  controls.target.add(step);
}

function frame() {
  requestAnimationFrame(frame);
  const r = clock ? clock.tickAt(performance.now()) : null;
  if (r !== null) {
    for (const av of avatarsById.values()) av.late = av.draw(r) === SAMPLED.HELD_NEWEST;
    followWalker();
  }
  controls.update();
  renderer.render(scene, camera);
}

async function main() {
  setupControls();
  resize();
  frameGrid(0);
  requestAnimationFrame(frame);
  setInterval(refreshPanel, PANEL_REFRESH_MS);
  setInterval(requestStats, STATS_REQUEST_MS);
  let list;
  try {
    list = await fetchAvatarList();
  } catch (e) {
    report(e.message);
    return;
  }
  // The grid first, so that the SKELETONs find their avatars in their places.
  listedCount = list.length;
  list.forEach((a, k) => avatars.set(a.name, new Avatar(a.name, k)));
  frameGrid(list.length);
  listed = true;
  connect();
}

main();
