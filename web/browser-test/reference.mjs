// reference.mjs: how far a decoded pose may be from `posecast-client sample` of the same file
// (PROTOCOL.md §6's stated errors), for the browser test and the node test of live captures.
// Pure functions; errors are values: {error: message} or {worst}.
//
// A pose here is {local, world, skeleton}: local[node] = {t, r, s} per SKELETON node, world =
// 16·joints floats (each joint's world matrix, glTF column-major, skin order), skeleton =
// {nodes: [{name}], joints: [node index], rotationBits, translationBits, translationMin,
// translationMax}. A reference is one frame of `sample`'s JSON: {trs} (--space local) or
// {matrices} (--space model), joints in the file's skin order.

/** Parent of every glTF node (−1 for roots), and the JSON, from a GLB's JSON chunk. */
export function gltfHierarchy(glb) {
  const json = JSON.parse(glb.toString('utf8', 20, 20 + glb.readUInt32LE(12)));
  const parent = new Array(json.nodes.length).fill(-1);
  json.nodes.forEach((n, i) => (n.children || []).forEach((c) => { parent[c] = i; }));
  return { json, parent };
}

/** 2·atan2(|vector part of conj(q)·p|, |its w|): the angle between two rotations, exact near 0. */
export function rotationAngle(q, p) {
  const [x, y, z, w] = q, [a, b, c, d] = p;
  const rx = w * a - x * d - y * c + z * b, ry = w * b + x * c - y * d - z * a, rz = w * c - x * b + y * a - z * d;
  return 2 * Math.atan2(Math.hypot(rx, ry, rz), Math.abs(w * d + x * a + y * b + z * c));
}

/**
 * A TRS_Q pose of a file's skin 0 against `sample` of the file (PROTOCOL.md §6): rotation
 * ≤ 2·√12·e rad (e = half a step, √2/(2^R − 1)/2), translation per axis ≤ half a step of the
 * bounds plus half an f32 ulp, scale 1 (this check takes files that scale nothing: has_scale 0
 * decodes to exactly 1). World matrices: each node on a joint's path from the scene root adds
 * its rotation error to the angle below it, and its translation error plus the angle above it
 * times its offset to the position error: |Δworld.t| ≤ Σ (√3·eₜ + Θ(parent)·|t|), and each
 * element of the rotation part differs by at most the summed angle Θ; f32 arithmetic adds
 * well under 1e-6 on a ~1 m avatar, allowed as 2e-6.
 * Returns {worst: {rot, t, world}} (each the largest error as a fraction of its bound) or {error}.
 */
export function compareTrsQ(pose, refLocal, refModel, jointNames, gltf) {
  const sk = pose.skeleton, R = sk.rotationBits, B = sk.translationBits;
  const rotBound = 2 * Math.sqrt(12) * (Math.SQRT2 / (2 ** R - 1) / 2);
  const tStep = sk.translationMin.map((lo, a) => (sk.translationMax[a] - lo) / (2 ** B - 1));
  const tBound = (a, v) => tStep[a] / 2 + Math.abs(v) * 2 ** -24 + 1e-9;
  const names = sk.joints.map((node) => sk.nodes[node].name);
  if (JSON.stringify(names) !== JSON.stringify(jointNames)) return { error: `joints ${names} decoded, ${jointNames} in the file` };
  const worst = { rot: 0, t: 0, world: 0 };
  for (let j = 0; j < sk.joints.length; j++) {
    const got = pose.local[sk.joints[j]], ref = refLocal.trs[j];
    const angle = rotationAngle(got.r, ref.r);
    if (!(angle <= rotBound)) return { error: `${names[j]}: rotation off by ${angle} rad, TRS_Q allows ${rotBound}` };
    worst.rot = Math.max(worst.rot, angle / rotBound);
    for (let a = 0; a < 3; a++) {
      const d = Math.abs(got.t[a] - ref.t[a]);
      if (!(d <= tBound(a, ref.t[a]))) return { error: `${names[j]}: translation[${a}] ${got.t[a]} vs ${ref.t[a]}, TRS_Q allows ${tBound(a, ref.t[a])}` };
      worst.t = Math.max(worst.t, d / tBound(a, ref.t[a]));
      if (ref.s[a] !== 1) return { error: `${names[j]}: the file scales (${ref.s}); this check takes scale 1 only` };
      if (got.s[a] !== 1) return { error: `${names[j]}: scale ${got.s}, has_scale 0 decodes to exactly 1` };
    }
  }
  // The error carried down each joint's path: angle Θ and position bound per glTF node.
  const { json, parent } = gltf;
  const animated = new Set((json.animations || []).flatMap((an) => an.channels.map((c) => c.target.node)));
  const jointOf = new Map(json.skins[0].joints.map((node, j) => [node, j]));
  const theta = new Map(), pos = new Map();
  const eT = Math.sqrt(3) * Math.max(...tStep) / 2;
  for (const start of json.skins[0].joints) {
    const path = [];
    for (let n = start; n >= 0 && !theta.has(n); n = parent[n]) path.unshift(n);
    for (const node of path) {
      let t;
      if (jointOf.has(node)) t = refLocal.trs[jointOf.get(node)].t;
      else if (animated.has(node)) return { error: `helper node ${node} is animated; this bound needs its sampled translation` };
      else t = json.nodes[node].translation || [0, 0, 0];
      const p = parent[node], thetaParent = p >= 0 ? theta.get(p) : 0, posParent = p >= 0 ? pos.get(p) : 0;
      theta.set(node, thetaParent + rotBound);
      pos.set(node, posParent + eT + thetaParent * Math.hypot(...t));
    }
  }
  for (let j = 0; j < json.skins[0].joints.length; j++) {
    const node = json.skins[0].joints[j], ref = refModel.matrices[j];
    for (let k = 0; k < 16; k++) {
      if (k % 4 === 3) continue; // the fourth row is 0 0 0 1 by construction
      const allowed = (k >= 12 ? pos.get(node) : theta.get(node)) + 2e-6;
      const got = pose.world[j * 16 + k], d = Math.abs(got - ref[k]);
      if (!(d <= allowed)) return { error: `${names[j]}: world[${k}] ${got} vs ${ref[k]} (sample --space model), allowed ${allowed}` };
      worst.world = Math.max(worst.world, d / allowed);
    }
  }
  return { worst };
}

/**
 * An exact encoding (TRS_F32, MAT43_F32): world matrices equal `sample`'s to f32 precision,
 * 1e-5 on a ~1 m avatar. Returns {worst} (the largest difference) or {error}.
 */
export function compareExact(world, refModel, jointNames) {
  let worst = 0;
  for (let j = 0; j < refModel.matrices.length; j++) {
    const ref = refModel.matrices[j];
    for (let k = 0; k < 16; k++) {
      const d = Math.abs(world[j * 16 + k] - ref[k]);
      if (!(d <= 1e-5)) return { error: `${jointNames[j]}: world[${k}] ${world[j * 16 + k]} vs ${ref[k]}` };
      worst = Math.max(worst, d);
    }
  }
  return { worst };
}
