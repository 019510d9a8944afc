// pipeline record: the WebXR page. Shows the task scene at true scale in the robot's world
// frame, lets the demonstrator grab the object (controller squeeze or hand pinch), streams the
// OBJECT's pose for every XR frame (stamped with the frame's predicted display time) over a
// WebSocket, shows and records penetration of the reference brick / ceiling frame, and after
// "save" draws the server's constant-screw segments and guiding poses (or the refusal).
//
// Query: token (required), emulate=quest (load IWER: an emulated Quest 3 driven from the
// desktop), hz=72|90 (emulated display rate), clock=virtual (emulation only: the emulated
// headset's display clock advances exactly 1/hz per frame, for tests that must not depend on
// the machine's speed).
import * as THREE from 'three';

const query = new URLSearchParams(location.search);
const token = query.get('token') || '';
const emulate = query.get('emulate');
const hz = Number(query.get('hz') || 72);
const virtualClock = query.get('clock') === 'virtual';
const $ = (id) => document.getElementById(id);

// ------------------------------------------------------------------ emulation (IWER)
let xrDevice = null;
if (emulate) {
  installDisplayClock(hz, virtualClock);
  const IWER = await import('./vendor/iwer/iwer.module.min.js');
  xrDevice = new IWER.XRDevice(IWER.metaQuest3);
  xrDevice.installRuntime({ forceInstall: true });
}

// The emulated headset's display: window.requestAnimationFrame (which IWER's frame loop uses)
// fires at `rate` Hz; with `virtual`, performance.now() is the emulated display clock.
function installDisplayClock(rate, virtual) {
  const period = 1000 / rate;
  const realNow = performance.now.bind(performance);
  let vt = realNow();
  if (virtual) performance.now = () => vt;
  let queue = [];
  let handle = 0;
  let next = realNow();
  const chan = new MessageChannel();
  function tick() {
    if (virtual) vt += period;
    const cbs = queue;
    queue = [];
    const t = performance.now();
    if (window.beforeXRFrame) window.beforeXRFrame(t);   // scripted input, before IWER samples it
    for (const [, cb] of cbs) {
      try { cb(t); } catch (e) { console.error(e); }
    }
    if (virtual) { chan.port2.postMessage(0); return; }
    next += period;
    const now = realNow();
    // fell behind: skip to the next vsync slot (a dropped frame, as a compositor does), never
    // a burst of frames a millisecond apart
    if (next < now) next += period * Math.ceil((now - next) / period);
    setTimeout(tick, Math.max(0, next - now));
  }
  chan.port1.onmessage = () => setTimeout(tick, 0);
  window.requestAnimationFrame = (cb) => { queue.push([++handle, cb]); return handle; };
  window.cancelAnimationFrame = (h) => { queue = queue.filter((e) => e[0] !== h); };
  setTimeout(tick, 0);
}

// ------------------------------------------------------------------ scene
const sceneSpec = await (await fetch(`./api/scene?token=${encodeURIComponent(token)}`)).json();
const kind = sceneSpec.kind;
const size = sceneSpec.object_size_m;

// emulation renders in software on most desktops without a GPU: no multisampling there
const renderer = new THREE.WebGLRenderer({ antialias: !emulate, preserveDrawingBuffer: !!emulate });
renderer.setPixelRatio(emulate ? 1 : Math.min(window.devicePixelRatio, 2));
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.xr.enabled = true;
renderer.xr.setReferenceSpaceType('local-floor');
document.body.appendChild(renderer.domElement);

const scene3 = new THREE.Scene();
scene3.background = new THREE.Color(0x2a2f36);
scene3.add(new THREE.HemisphereLight(0xffffff, 0x404048, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.5);
sun.position.set(1, 3, 2);
scene3.add(sun);

// World root: the robot's world frame (Z up). The demonstrator stands on the far side of the
// task from the robot, 0.45 m from the task's centre, facing the robot (XR local-floor: the
// user at the origin looking along -Z, Y up).
const world = new THREE.Group();
world.matrixAutoUpdate = false;
scene3.add(world);
const base = new THREE.Vector3(...sceneSpec.base.position_m);
const c = new THREE.Vector3(...sceneSpec.O1.position_m).add(new THREE.Vector3(...sceneSpec.O2.position_m)).multiplyScalar(0.5);
const d = new THREE.Vector3(c.x - base.x, c.y - base.y, 0);
if (d.lengthSq() < 1e-6) d.set(1, 0, 0);
d.normalize();
const user = new THREE.Vector3(c.x, c.y, 0).addScaledVector(d, 0.45);
{
  const ez = d.clone(), ey = new THREE.Vector3(0, 0, 1), ex = new THREE.Vector3().crossVectors(ey, ez);
  const M = new THREE.Matrix4().set(ex.x, ex.y, ex.z, 0, ey.x, ey.y, ey.z, 0, ez.x, ez.y, ez.z, 0, 0, 0, 0, 1);
  const p = user.clone().applyMatrix4(M).negate();
  M.setPosition(p);
  world.matrix.copy(M);
  world.updateMatrixWorld(true);
}
const xrFromWorld = world.matrix.clone();
const worldFromXR = world.matrix.clone().invert();

function poseMatrix(pose) {
  const [w, x, y, z] = pose.quat_wxyz;
  return new THREE.Matrix4().compose(new THREE.Vector3(...pose.position_m),
    new THREE.Quaternion(x, y, z, w), new THREE.Vector3(1, 1, 1));
}
function addBox(spec, color, opacity = 1, parent = world) {
  const m = new THREE.Mesh(new THREE.BoxGeometry(...spec.size_m),
    new THREE.MeshStandardMaterial({ color, transparent: opacity < 1, opacity, roughness: 0.8 }));
  m.matrixAutoUpdate = false;
  m.matrix.copy(poseMatrix(spec));
  parent.add(m);
  return m;
}
function edges(mesh, color) {
  const e = new THREE.LineSegments(new THREE.EdgesGeometry(mesh.geometry),
    new THREE.LineBasicMaterial({ color }));
  mesh.add(e);
  return e;
}

// floor grid in the world's XY plane
const grid = new THREE.GridHelper(4, 40, 0x556070, 0x3a4048);
grid.rotation.x = Math.PI / 2;
world.add(grid);
// robot base and reach envelope
{
  const b = new THREE.Mesh(new THREE.CylinderGeometry(0.11, 0.11, 0.333, 32),
    new THREE.MeshStandardMaterial({ color: 0xeeeeee }));
  b.matrixAutoUpdate = false;
  b.matrix.copy(poseMatrix(sceneSpec.base)).multiply(
    new THREE.Matrix4().makeRotationX(Math.PI / 2).setPosition(0, 0, 0.1665));
  world.add(b);
  const r = sceneSpec.reach;
  const env = new THREE.Mesh(new THREE.SphereGeometry(r.radius_m, 48, 24, 0, 2 * Math.PI, 0, Math.PI),
    new THREE.MeshBasicMaterial({ color: 0x4aa3ff, transparent: true, opacity: 0.07,
      side: THREE.DoubleSide, depthWrite: false,
      clippingPlanes: [new THREE.Plane(new THREE.Vector3(0, 1, 0), 0)] }));
  env.position.set(...r.centre_m);
  world.add(env);
  const ring = new THREE.Mesh(new THREE.TorusGeometry(Math.sqrt(Math.max(r.radius_m ** 2 - r.centre_m[2] ** 2, 0)), 0.004, 6, 96),
    new THREE.MeshBasicMaterial({ color: 0x4aa3ff }));
  ring.position.set(r.centre_m[0], r.centre_m[1], 0.001);
  world.add(ring);
}
// static boxes (pile, plinths, frame) and the reference
const solids = [];
for (const b of sceneSpec.boxes) {
  const color = b.role.startsWith('frame_') ? 0xd8d8d8 : (b.role === 'source' ? 0xa0522d : 0x777777);
  const m = addBox(b, color, b.role === 'source' ? 0.85 : 1);
  if (b.solid) solids.push(b);
  if (b.role === 'source') edges(m, 0x3b1c0c);
}
if (sceneSpec.reference_box) {
  edges(addBox(sceneSpec.reference_box, 0xb5651d), 0x3b1c0c);
  solids.push(sceneSpec.reference_box);
}
// the goal, as a ghost
const ghost = addBox({ size_m: size, ...sceneSpec.O2 }, 0x7bd88f, 0.25);
edges(ghost, 0x7bd88f);

// the object
const objColor = kind === 'brick' ? 0xc8733a : 0xf2efe6;
const objMat = new THREE.MeshStandardMaterial({ color: objColor, roughness: 0.7 });
const obj = new THREE.Mesh(new THREE.BoxGeometry(...size), objMat);
obj.matrixAutoUpdate = false;
edges(obj, 0x222222);
world.add(obj);
const T_world_O1 = poseMatrix(sceneSpec.O1);
const T_world_O2 = poseMatrix(sceneSpec.O2);
let T_world_obj = T_world_O1.clone();

// the in-headset panel (a canvas texture above the task)
const panelCanvas = document.createElement('canvas');
panelCanvas.width = 1024; panelCanvas.height = 384;
const panelTex = new THREE.CanvasTexture(panelCanvas);
const panel3 = new THREE.Mesh(new THREE.PlaneGeometry(0.64, 0.24),
  new THREE.MeshBasicMaterial({ map: panelTex, transparent: true }));
panel3.position.set(0, 1.45, -1.1);
scene3.add(panel3);
function drawPanel(lines) {
  const g = panelCanvas.getContext('2d');
  g.clearRect(0, 0, 1024, 384);
  g.fillStyle = 'rgba(20,22,26,0.85)';
  g.fillRect(0, 0, 1024, 384);
  g.font = '34px sans-serif';
  lines.slice(0, 8).forEach((l, i) => {
    g.fillStyle = l.startsWith('!') ? '#ff6b6b' : (l.startsWith('+') ? '#7bd88f' : '#eeeeee');
    g.fillText(l.replace(/^[!+]/, ''), 24, 50 + i * 44, 976);
  });
  panelTex.needsUpdate = true;
}

// the emulated headset looks at the task from where the demonstrator stands
if (xrDevice) {
  const head = new THREE.Object3D();
  head.position.set(0, 1.55, 0);
  head.lookAt(c.clone().setZ(0.15).applyMatrix4(xrFromWorld));
  head.rotateY(Math.PI);   // Object3D.lookAt points +Z at the target; a camera looks along -Z
  xrDevice.position.set(head.position.x, head.position.y, head.position.z);
  xrDevice.quaternion.set(head.quaternion.x, head.quaternion.y, head.quaternion.z, head.quaternion.w);
}
panel3.position.copy(new THREE.Vector3(c.x, c.y, 0.85).addScaledVector(d, -0.55).applyMatrix4(xrFromWorld));
panel3.lookAt(new THREE.Vector3(0, 1.55, 0));

// desktop camera (before entering VR, and for screenshots)
const camera = new THREE.PerspectiveCamera(60, window.innerWidth / window.innerHeight, 0.02, 20);
{
  const tile = kind === 'tile';   // a ceiling is seen from below, a wall from above
  const eye = new THREE.Vector3(c.x, c.y, 0).addScaledVector(d, tile ? 1.4 : 0.95).setZ(tile ? 0.35 : 1.05).applyMatrix4(xrFromWorld);
  const at = c.clone().setZ(tile ? 0.7 : 0.2).applyMatrix4(xrFromWorld);
  camera.position.copy(eye);
  camera.lookAt(at);
}
window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});
renderer.localClippingEnabled = true;

// ------------------------------------------------------------------ penetration (OBB SAT)
const _m = new THREE.Matrix4();
function obbAxes(M) {
  const e = M.elements;
  return [new THREE.Vector3(e[0], e[1], e[2]), new THREE.Vector3(e[4], e[5], e[6]),
    new THREE.Vector3(e[8], e[9], e[10])];
}
// Depth [m] of the overlap of two boxes (0 when separated): the smallest overlap over the 15
// separating-axis candidates.
function overlapDepth(MA, hA, MB, hB) {
  const A = obbAxes(MA), B = obbAxes(MB);
  const t = new THREE.Vector3().setFromMatrixPosition(MB).sub(new THREE.Vector3().setFromMatrixPosition(MA));
  const axes = [...A, ...B];
  for (const a of A) for (const b of B) {
    const x = new THREE.Vector3().crossVectors(a, b);
    if (x.lengthSq() > 1e-10) axes.push(x.normalize());
  }
  let depth = Infinity;
  for (const L of axes) {
    const rA = hA[0] * Math.abs(A[0].dot(L)) + hA[1] * Math.abs(A[1].dot(L)) + hA[2] * Math.abs(A[2].dot(L));
    const rB = hB[0] * Math.abs(B[0].dot(L)) + hB[1] * Math.abs(B[1].dot(L)) + hB[2] * Math.abs(B[2].dot(L));
    const o = rA + rB - Math.abs(t.dot(L));
    if (o <= 0) return 0;
    depth = Math.min(depth, o);
  }
  return depth;
}
const solidMats = solids.map((s) => poseMatrix(s));
const solidHalf = solids.map((s) => s.size_m.map((v) => v / 2));
const objHalf = size.map((v) => v / 2);
function penetration(T) {
  let worst = 0;
  for (let i = 0; i < solids.length; i++) worst = Math.max(worst, overlapDepth(T, objHalf, solidMats[i], solidHalf[i]));
  return worst;
}
const PEN_TOL_M = 0.001;

// ------------------------------------------------------------------ connection
const wsUrl = `${location.protocol === 'https:' ? 'wss' : 'ws'}://${location.host}/ws?token=${encodeURIComponent(token)}`;
const ws = new WebSocket(wsUrl);
let wsOpen = false;
const pending = [];
ws.onopen = () => { wsOpen = true; setStatus(); };
ws.onclose = () => { wsOpen = false; setStatus('!connection to pipeline record closed'); };
ws.onmessage = (ev) => {
  const msg = JSON.parse(ev.data);
  if (msg.type === 'result') showResult(msg);
};

// ------------------------------------------------------------------ state
const rec = {
  scene: sceneSpec, state: 'idle', frames: 0, rendered: 0, sent: 0, penFrames: 0,
  maxPen: 0, redFrames: 0, lastResult: null, saveClickedAt: 0, shownAt: 0,
  script: null, scriptFrame: 0, grabbed: false, session: null, xrDevice,
  worldToXR: (p) => new THREE.Vector3(...p).applyMatrix4(xrFromWorld).toArray(),
  objectPose: () => poseArrays(T_world_obj),
  objectRed: () => objMat.color.getHex() === 0xff3030,
};
window.rec = rec;
let resultGroup = null;
let grab = null;        // {src, T_grip_obj}
let settle = null;      // {from, t0} glide into the goal after release
const prevButtons = new Map();

function setStatus(extra) {
  const lines = [
    `${kind} demonstration, activity ${sceneSpec.activity}`,
    rec.session ? `recording: ${rec.frames} frames streamed` + (rec.grabbed ? ' (holding)' : '') : 'not in VR',
    rec.maxPen > PEN_TOL_M ? `!penetration: ${(rec.maxPen * 1000).toFixed(1)} mm deep, ${rec.penFrames} frames` : 'no penetration',
  ];
  if (extra) lines.push(extra);
  $('status').textContent = lines.map((l) => l.replace(/^[!+]/, '')).join('\n');
  $('status').className = rec.maxPen > PEN_TOL_M ? 'bad' : '';
  drawPanel(lines.concat(resultLines).concat(['A: save   B: retry   squeeze: grab']));
}
let resultLines = [];

function poseArrays(M) {
  const p = new THREE.Vector3(), q = new THREE.Quaternion(), s = new THREE.Vector3();
  M.decompose(p, q, s);
  return [p.x, p.y, p.z, q.x, q.y, q.z, q.w];
}

function beginTake() {
  T_world_obj.copy(T_world_O1);
  grab = null; settle = null;
  rec.frames = 0; rec.rendered = 0; rec.sent = 0; rec.penFrames = 0; rec.maxPen = 0; rec.redFrames = 0;
  rec.grabbed = false; rec.state = 'recording';
  const dev = xrDevice ? `IWER ${xrDevice.name || 'Meta Quest 3'} (emulated)` : navigator.userAgent;
  const rate = (rec.session && rec.session.frameRate) || hz;
  ws.send(JSON.stringify({ type: 'begin', device: dev, rate_hz: rate }));
  clearResult();
  setStatus();
}
function retry() { ws.send(JSON.stringify({ type: 'retry' })); beginTake(); }
function save() {
  if (rec.state !== 'recording') return;
  rec.state = 'saving';
  rec.saveClickedAt = performance.now();
  rec.saveClickedReal = Date.now();
  ws.send(JSON.stringify({ type: 'save', rendered: rec.rendered }));
  setStatus('saving and checking...');
}
function clearResult() {
  if (resultGroup) { world.remove(resultGroup); resultGroup = null; }
  resultLines = [];
  $('result').textContent = '';
}
const PALETTE = [0x1f77b4, 0xff7f0e, 0x2ca02c, 0xd62728, 0x9467bd, 0x8c564b, 0xe377c2, 0x7f7f7f, 0xbcbd22, 0x17becf];
function showResult(msg) {
  rec.lastResult = msg;
  clearResult();
  if (msg.ok) {
    resultGroup = new THREE.Group();
    msg.segments.forEach((s, i) => {
      const pts = s.points_m.map((p) => new THREE.Vector3(...p));
      const col = PALETTE[i % PALETTE.length];
      resultGroup.add(new THREE.Line(new THREE.BufferGeometry().setFromPoints(pts),
        new THREE.LineBasicMaterial({ color: col })));
      const dot = new THREE.Mesh(new THREE.SphereGeometry(0.006, 10, 8), new THREE.MeshBasicMaterial({ color: col }));
      dot.position.copy(pts[pts.length - 1]);
      resultGroup.add(dot);
    });
    for (const g of msg.guiding) {
      const a = new THREE.AxesHelper(0.04);
      a.matrixAutoUpdate = false;
      a.matrix.fromArray(g.T_world_G.flat()).transpose();
      resultGroup.add(a);
    }
    world.add(resultGroup);
    const byObj = {};
    for (const g of msg.guiding) byObj[g.object] = (byObj[g.object] || 0) + 1;
    resultLines = [`+saved ${msg.name}: ${msg.segments.length} constant-screw segments`,
      `guiding poses ${Object.entries(byObj).map(([k, v]) => `${k} ${v}`).join(', ')}; ${msg.samples} samples, ${msg.duration_s.toFixed(1)} s`,
      `frames received ${msg.received} / rendered ${msg.rendered}`];
    if (msg.penetration && msg.penetration.frames) resultLines.push(`!recorded penetration: ${(msg.penetration.max_m * 1000).toFixed(1)} mm, ${msg.penetration.frames} frames`);
    rec.state = 'saved';
  } else {
    resultLines = ['!refused: ' + msg.error];
    rec.state = 'recording';   // keep the take: the user may retry
  }
  $('result').textContent = resultLines.map((l) => l.replace(/^[!+]/, '')).join('\n');
  $('result').className = msg.ok ? 'good' : 'bad';
  // shown: after the next rendered frame
  requestAnimationFrame(() => { rec.shownAt = performance.now(); rec.shownReal = Date.now(); });
  setStatus();
}

// ------------------------------------------------------------------ input
function gripWorld(frame, refSpace, src) {
  let pose = null, pressed = false;
  if (src.hand && frame.getJointPose) {
    const th = frame.getJointPose(src.hand.get('thumb-tip'), refSpace);
    const ix = frame.getJointPose(src.hand.get('index-finger-tip'), refSpace);
    if (th && ix) {
      const a = th.transform.position, b = ix.transform.position;
      const dist = Math.hypot(a.x - b.x, a.y - b.y, a.z - b.z);
      pressed = dist < 0.02;
      const o = ix.transform.orientation;
      pose = new THREE.Matrix4().compose(new THREE.Vector3((a.x + b.x) / 2, (a.y + b.y) / 2, (a.z + b.z) / 2),
        new THREE.Quaternion(o.x, o.y, o.z, o.w), new THREE.Vector3(1, 1, 1));
    }
  } else if (src.gripSpace) {
    const p = frame.getPose(src.gripSpace, refSpace);
    if (p) pose = new THREE.Matrix4().fromArray(p.transform.matrix);
    pressed = !!(src.gamepad && src.gamepad.buttons[1] && src.gamepad.buttons[1].value > 0.5);
  }
  return pose ? { T: worldFromXR.clone().multiply(pose), pressed } : null;
}
function edge(src, idx) {
  const b = src.gamepad && src.gamepad.buttons[idx];
  const key = `${src.handedness}:${idx}`;
  const now = !!(b && b.pressed);
  const was = prevButtons.get(key) || false;
  prevButtons.set(key, now);
  return now && !was;
}
const GRAB_REACH_M = 0.12;
const SNAP_POS_M = 0.025, SNAP_ROT_RAD = 0.15, SETTLE_S = 0.25;

function angleBetween(A, B) {
  const qa = new THREE.Quaternion().setFromRotationMatrix(A), qb = new THREE.Quaternion().setFromRotationMatrix(B);
  return qa.angleTo(qb);
}
function step(time, frame) {
  const refSpace = renderer.xr.getReferenceSpace();
  const session = frame.session;
  for (const src of session.inputSources) {
    const g = gripWorld(frame, refSpace, src);
    if (src.gamepad) {
      if (edge(src, 4)) save();          // A / X
      if (edge(src, 5)) retry();         // B / Y
    }
    if (!g) continue;
    if (!grab && g.pressed && rec.state === 'recording') {
      const p = new THREE.Vector3().setFromMatrixPosition(g.T), o = new THREE.Vector3().setFromMatrixPosition(T_world_obj);
      if (p.distanceTo(o) < GRAB_REACH_M) {
        grab = { src, T_grip_obj: g.T.clone().invert().multiply(T_world_obj) };
        settle = null;
      }
    } else if (grab && grab.src === src) {
      if (g.pressed) {
        T_world_obj.copy(g.T).multiply(grab.T_grip_obj);
      } else {
        grab = null;
        const p = new THREE.Vector3().setFromMatrixPosition(T_world_obj), p2 = new THREE.Vector3().setFromMatrixPosition(T_world_O2);
        if (p.distanceTo(p2) < SNAP_POS_M && angleBetween(T_world_obj, T_world_O2) < SNAP_ROT_RAD) {
          settle = { from: T_world_obj.clone(), t0: time };
        }
      }
    }
  }
  rec.grabbed = !!grab;
  if (settle) {        // glide into the seat, as the object settles under gravity
    const s = Math.min(1, (time - settle.t0) / (SETTLE_S * 1000));
    const a = new THREE.Vector3(), qa = new THREE.Quaternion(), b = new THREE.Vector3(), qb = new THREE.Quaternion(), sc = new THREE.Vector3();
    settle.from.decompose(a, qa, sc);
    T_world_O2.decompose(b, qb, sc);
    const e = s * s * (3 - 2 * s);
    T_world_obj.compose(a.lerp(b, e), qa.slerp(qb, e), new THREE.Vector3(1, 1, 1));
    if (s >= 1) settle = null;
  }
  obj.matrix.copy(T_world_obj);
  const pen = penetration(T_world_obj);
  const red = pen > PEN_TOL_M;
  objMat.color.setHex(red ? 0xff3030 : objColor);
  if (rec.state === 'recording') {
    rec.rendered += 1;
    if (red) { rec.penFrames += 1; rec.redFrames += 1; }
    rec.maxPen = Math.max(rec.maxPen, pen);
    if (wsOpen) {
      ws.send(JSON.stringify([time, ...poseArrays(T_world_obj), pen]));
      rec.sent += 1;
    }
    rec.frames = rec.sent;
    if (rec.rendered % 9 === 0 || red) setStatus();
  }
}

// A scripted controller (tests, benchmark): rec.script(i) -> {p: world [x,y,z], q: world
// quaternion [x,y,z,w] of the grip, squeeze: bool, done: bool} moves IWER's right controller.
const qXR = new THREE.Quaternion().setFromRotationMatrix(xrFromWorld);
if (xrDevice) window.beforeXRFrame = () => { if (rec.script && rec.session) runScript(); };
function runScript() {
  const s = rec.script(rec.scriptFrame++);
  if (!s || !xrDevice) return;
  const ctl = xrDevice.controllers.right;
  const p = new THREE.Vector3(...s.p).applyMatrix4(xrFromWorld);
  ctl.position.set(p.x, p.y, p.z);
  const q = qXR.clone().multiply(new THREE.Quaternion(...(s.q || [0, 0, 0, 1])));
  ctl.quaternion.set(q.x, q.y, q.z, q.w);
  ctl.updateButtonValue('squeeze', s.squeeze ? 1 : 0);
  if (s.done) { rec.script = null; if (s.save) save(); }
}

// ------------------------------------------------------------------ desktop keyboard (emulation)
const keys = new Set();
window.addEventListener('keydown', (e) => {
  keys.add(e.key.toLowerCase());
  if (e.key === ' ' && xrDevice) xrDevice.controllers.right.updateButtonValue('squeeze', 1);
});
window.addEventListener('keyup', (e) => {
  keys.delete(e.key.toLowerCase());
  if (e.key === ' ' && xrDevice) xrDevice.controllers.right.updateButtonValue('squeeze', 0);
});
function keyboardDrive(dt) {
  if (!xrDevice || rec.script || !rec.session) return;
  const v = 0.25 * dt;   // m/s in XR space
  const ctl = xrDevice.controllers.right;
  const m = { w: [0, 0, -v], s: [0, 0, v], a: [-v, 0, 0], d: [v, 0, 0], r: [0, v, 0], f: [0, -v, 0] };
  for (const [k, dv] of Object.entries(m)) if (keys.has(k)) ctl.position.set(ctl.position.x + dv[0], ctl.position.y + dv[1], ctl.position.z + dv[2]);
}

// ------------------------------------------------------------------ loop, buttons
let last = 0;
renderer.setAnimationLoop((time, frame) => {
  keyboardDrive(last ? (time - last) / 1000 : 0);
  last = time;
  if (frame) step(time, frame);
  renderer.render(scene3, camera);
});

$('enter').onclick = async () => {
  if (rec.session) { rec.session.end(); return; }
  if (!navigator.xr) { setStatus('!this browser has no WebXR: open the page on the headset, or add ?emulate=quest'); return; }
  const session = await navigator.xr.requestSession('immersive-vr', {
    requiredFeatures: ['local-floor'], optionalFeatures: ['hand-tracking'] });
  if (session.updateTargetFrameRate && session.supportedFrameRates && [...session.supportedFrameRates].includes(hz)) {
    try { await session.updateTargetFrameRate(hz); } catch (e) { /* keep the device's rate */ }
  }
  rec.session = session;
  session.addEventListener('end', () => { rec.session = null; rec.state = 'idle'; $('enter').textContent = 'Enter VR'; setStatus(); });
  await renderer.xr.setSession(session);
  $('enter').textContent = 'Exit VR';
  $('retry').disabled = false; $('save').disabled = false;
  beginTake();
};
$('retry').onclick = retry;
$('save').onclick = save;
$('enter').disabled = false;
$('task').textContent = kind === 'brick'
  ? 'Grab the brick on the pile (squeeze), carry it to the green ghost beside the reference brick, release.'
  : 'Grab the tile on its station (squeeze), pass it up through the frame, seat it on the green ghost, release.';
$('help').textContent = emulate
  ? 'Emulated Quest (IWER): Enter VR, then W/S A/D R/F move the right controller, hold Space to squeeze.'
  : 'On the headset: Enter VR. Squeeze (or pinch) to grab; A saves, B retries.';
setStatus();
rec.ready = true;
