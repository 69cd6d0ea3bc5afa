// The canvas renderer of MuJoCo scenes shared by the labelling page (reed-teacher) and the
// policy player (reed-actor eval --html): geoms posed by `Kinematics` (per geom its world
// position and row-major rotation, 12 numbers a frame), drawn with a pinhole camera.
// `prepare(x)` fills each segment's `meanZ`; `drawSegment(canvas, scene, seg, frame, label)`
// draws one frame.
// ---- drawing: geoms posed by MuJoCo kinematics, projected by a pinhole camera ----------
const sub = (a, b) => [a[0] - b[0], a[1] - b[1], a[2] - b[2]];
const dot = (a, b) => a[0] * b[0] + a[1] * b[1] + a[2] * b[2];
const cross = (a, b) => [a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]];
const norm = a => { const n = Math.hypot(a[0], a[1], a[2]) || 1; return [a[0] / n, a[1] / n, a[2] / n]; };
const LIGHT = norm([-0.3, -0.5, 0.8]);

function prepare(pair) {
  // A planar task's camera keeps one height per segment: the mean of its torso heights.
  for (const s of pair.segments) {
    s.meanZ = s.follow.reduce((a, f) => a + f[2], 0) / s.follow.length;
  }
  return pair;
}

function camera(scene, seg, fi, W, H) {
  const c = scene.camera;
  let t = c.fixed_target || seg.follow[fi];
  if (c.planar) t = [t[0], 0, seg.meanZ];
  const az = c.azimuth * Math.PI / 180, el = c.elevation * Math.PI / 180;
  const f = [Math.cos(el) * Math.cos(az), Math.cos(el) * Math.sin(az), Math.sin(el)];
  const eye = [t[0] - c.distance * f[0], t[1] - c.distance * f[1], t[2] - c.distance * f[2]];
  const r = norm(cross(f, [0, 0, 1]));
  const u = cross(r, f);
  const focal = (H / 2) / Math.tan(c.fovy * Math.PI / 360);
  return { eye, f, r, u, focal, W, H, target: t };
}
function project(cam, p) {
  const v = sub(p, cam.eye);
  const z = dot(v, cam.f);
  return [cam.W / 2 + cam.focal * dot(v, cam.r) / z, cam.H / 2 - cam.focal * dot(v, cam.u) / z, z];
}
function css(rgba, k) {
  const c = i => Math.round(255 * Math.min(1, rgba[i] * k));
  return `rgba(${c(0)},${c(1)},${c(2)},${rgba[3]})`;
}

function drawFloor(ctx, cam, z0) {
  // The sky, then a checkerboard of 1 m squares around the target (dm_control's colours).
  const g = ctx.createLinearGradient(0, 0, 0, cam.H);
  g.addColorStop(0, "#6699cc"); g.addColorStop(1, "#1a2633");
  ctx.fillStyle = g; ctx.fillRect(0, 0, cam.W, cam.H);
  // The floor runs to the horizon (where the view is level); the squares lie on it.
  const h = norm([cam.f[0], cam.f[1], 0]);
  const horizon = cam.H / 2 - cam.focal * dot(h, cam.u) / dot(h, cam.f);
  ctx.fillStyle = "#22405e"; ctx.fillRect(0, Math.max(0, horizon), cam.W, cam.H);
  const cx = Math.floor(cam.target[0]), cy = Math.floor(cam.target[1]), R = 12;
  for (let i = -R; i < R; i++) for (let j = -R; j < R; j++) {
    const x = cx + i, y = cy + j;
    const pts = [[x, y, z0], [x + 1, y, z0], [x + 1, y + 1, z0], [x, y + 1, z0]].map(p => project(cam, p));
    if (pts.some(p => p[2] < 0.1)) continue;
    ctx.fillStyle = (x + y) & 1 ? "#1a3350" : "#2a4a6a";
    ctx.beginPath(); pts.forEach((p, k) => k ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])); ctx.closePath(); ctx.fill();
  }
}

function drawSegment(canvas, scene, seg, fi, side) {
  const ctx = canvas.getContext("2d");
  const cam = camera(scene, seg, fi, canvas.width, canvas.height);
  const poses = seg.frames[fi];
  const plane = scene.geoms.findIndex(g => g.shape === "plane");
  if (plane >= 0) drawFloor(ctx, cam, poses[12 * plane + 2]);
  else { ctx.fillStyle = "#26303d"; ctx.fillRect(0, 0, cam.W, cam.H); }
  const items = [];
  scene.geoms.forEach((g, i) => {
    if (g.shape === "plane") return;
    const o = 12 * i;
    const pos = [poses[o], poses[o + 1], poses[o + 2]];
    const m = poses.slice(o + 3, o + 12);
    const col = k => [m[k], m[3 + k], m[6 + k]];      // the geom's local axes in world
    const center = [0, 1, 2].map(a => pos[a] + m[3 * a] * g.offset[0] + m[3 * a + 1] * g.offset[1] + m[3 * a + 2] * g.offset[2]);
    const depth = project(cam, center)[2];
    if (depth > 0.05) items.push({ g, center, col, depth });
  });
  items.sort((a, b) => b.depth - a.depth);
  for (const it of items) drawGeom(ctx, cam, it);
  ctx.fillStyle = "rgba(255,255,255,.85)"; ctx.font = "bold 18px system-ui";
  ctx.fillText(side, 12, 26);
  ctx.fillStyle = "rgba(255,255,255,.35)";
  ctx.fillRect(0, cam.H - 4, cam.W * (fi + 1) / seg.frames.length, 4);
}

function drawGeom(ctx, cam, { g, center, col, depth }) {
  const s = g.size;
  const px = cam.focal / depth;
  if (g.shape === "capsule" || g.shape === "cylinder") {
    const ax = col(2);
    const a = project(cam, center.map((c, k) => c + ax[k] * s[1]));
    const b = project(cam, center.map((c, k) => c - ax[k] * s[1]));
    const w = 2 * s[0] * px;
    ctx.lineCap = g.shape === "capsule" ? "round" : "butt";
    ctx.strokeStyle = css(g.rgba, 0.6); ctx.lineWidth = w;
    ctx.beginPath(); ctx.moveTo(a[0], a[1]); ctx.lineTo(b[0], b[1]); ctx.stroke();
    // A highlight toward the light gives the tube its roundness.
    ctx.strokeStyle = css(g.rgba, 1.15); ctx.lineWidth = w * 0.45;
    const d = -0.18 * w;
    ctx.beginPath(); ctx.moveTo(a[0] + d * 0.3, a[1] + d); ctx.lineTo(b[0] + d * 0.3, b[1] + d); ctx.stroke();
  } else if (g.shape === "sphere" || g.shape === "ellipsoid") {
    const r = g.shape === "sphere" ? [s[0], s[0], s[0]] : s;
    // The screen ellipse of the unit sphere under A = J·R·diag(r), J the projection's
    // local Jacobian: its axes from the eigen-decomposition of A·Aᵀ.
    const axes = [0, 1, 2].map(k => col(k).map(v => v * r[k]));
    const A = [axes.map(v => px * dot(v, cam.r)), axes.map(v => -px * dot(v, cam.u))];
    const a = dot(A[0], A[0]), b = dot(A[0], A[1]), c = dot(A[1], A[1]);
    const h = Math.sqrt(((a - c) / 2) ** 2 + b * b);
    const l1 = Math.sqrt(Math.max((a + c) / 2 + h, 0)), l2 = Math.sqrt(Math.max((a + c) / 2 - h, 0));
    const ang = 0.5 * Math.atan2(2 * b, a - c);
    const p = project(cam, center);
    const grad = ctx.createRadialGradient(p[0] - l1 * 0.3, p[1] - l2 * 0.4, 1, p[0], p[1], Math.max(l1, l2));
    grad.addColorStop(0, css(g.rgba, 1.2)); grad.addColorStop(1, css(g.rgba, 0.55));
    ctx.fillStyle = grad;
    ctx.beginPath(); ctx.ellipse(p[0], p[1], Math.max(l1, 0.5), Math.max(l2, 0.5), ang, 0, 2 * Math.PI); ctx.fill();
  } else if (g.shape === "box") {
    const ax = [0, 1, 2].map(col);
    for (let k = 0; k < 3; k++) for (const sgn of [1, -1]) {
      const n = ax[k].map(v => v * sgn);
      const fc = center.map((c, i) => c + n[i] * s[k]);
      if (dot(n, sub(cam.eye, fc)) <= 0) continue;
      const [i1, i2] = [0, 1, 2].filter(i => i !== k);
      const corners = [[1, 1], [1, -1], [-1, -1], [-1, 1]].map(([p, q]) =>
        project(cam, fc.map((c, i) => c + ax[i1][i] * s[i1] * p + ax[i2][i] * s[i2] * q)));
      ctx.fillStyle = css(g.rgba, 0.5 + 0.5 * Math.max(0, dot(n, LIGHT)));
      ctx.beginPath(); corners.forEach((p, j) => j ? ctx.lineTo(p[0], p[1]) : ctx.moveTo(p[0], p[1])); ctx.closePath(); ctx.fill();
    }
  }
}

