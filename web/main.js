// volspring viewer: renders the streamed tissue, sends the probe and the controls.
// Binary frame layout: see python/volspring/apps/server/protocol.py (64-byte header, then float32 positions).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';
import { niceCeil, rampInto } from './colourmap.js';
import { drawSeries } from './plots.js';
import { Trainer } from './trainer.js';

const HEADER_BYTES = 76;
const MAGIC = 0x46505356; // 'VSPF' read as little-endian uint32
const FORCE_ARROW_M_PER_N = 0.03; // arrow length per newton (the legend says so)
const LATERAL = 0.35; // fraction of the drag that moves the probe sideways
const MAX_PUSH = 0.06; // metres
const KEY_PUSH_STEP = 0.001; // m per arrow key while a keyboard press is held
const FORCE_WINDOW_S = 10; // the force-over-time plot's span
const STALE_FRAMES_S = 3; // connected but no frame for this long: say so
const ABOVE_WALL = 0.004; // m: the camera stays this far above the chest wall's plane

const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- test / debug hook
const hook = {
  connected: false, framesReceived: 0, frameCounter: 0, lastForce: [0, 0, 0], forceMagnitude: 0,
  contact: false, contactPoint: null, lastPositionsChecksum: 0, maxDisplacement: 0, meanDisplacement: 0,
  fps: 0, streamFps: 0, n: 0, generation: 0, stats: {}, state: null, errors: [], pressing: false,
  device: null, topologies: 0, building: false, paused: false, framesApplied: 0, colourMode: 'skin',
  colourScaleMm: 0, depth: null, pressTrace: [], markMode: false, caseState: null, savedCase: null,
  cameraZ: 0, wallZ: 0, toolCentre: null, toolLag: 0, remoteDevice: null,
  send: (obj) => send(obj),
  sendRaw: (text) => { if (ws && ws.readyState === 1) ws.send(text); },
  // displacement since snapshot(): isolates the probe's effect from gravity sag
  snapshot: () => { snap = latestPositions ? new Float32Array(latestPositions) : null; },
  displacementSinceSnapshot: () => {
    if (!snap || !latestPositions || snap.length !== latestPositions.length) return null;
    let dmax = 0;
    for (let i = 0; i < snap.length; i += 3) {
      const d = Math.hypot(latestPositions[i] - snap[i], latestPositions[i + 1] - snap[i + 1],
        latestPositions[i + 2] - snap[i + 2]);
      if (d > dmax) dmax = d;
    }
    return dmax;
  },
  // the screen point of a world point, and whether the tissue there faces the camera unhidden
  screenOf: (p) => screenOf(new THREE.Vector3(...p)),
  // the same for a rest point on the skin, carried by its nearest vertex's displacement
  screenOfRest: (p) => {
    const v = trainer.nearestVertex(p), q = latestPositions || rest;
    return screenOf(new THREE.Vector3(p[0] + q[3 * v] - rest[3 * v], p[1] + q[3 * v + 1] - rest[3 * v + 1],
      p[2] + q[3 * v + 2] - rest[3 * v + 2]));
  },
  // the nearest distance from the drawn fingertip's centre to a surface node, m (the tool must not sink in)
  toolClearance: () => {
    if (!hook.toolCentre || !tissue) return null;
    const [x, y, z] = hook.toolCentre, p = tissue.geometry.attributes.position.array; // the drawn frame
    let d = Infinity;
    for (let i = 0; i < p.length; i += 3) d = Math.min(d, Math.hypot(p[i] - x, p[i + 1] - y, p[i + 2] - z));
    return d;
  },
  topView: () => topView(),
  resetView: () => resetView(),
};
let snap = null;
window.volspring = hook;

// ---------------------------------------------------------------- scene
const container = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 1.5));
const viewW = () => container.clientWidth || window.innerWidth;
const viewH = () => container.clientHeight || window.innerHeight;
renderer.setSize(viewW(), viewH());
renderer.outputColorSpace = THREE.SRGBColorSpace;
container.appendChild(renderer.domElement);
const canvas = renderer.domElement;
canvas.tabIndex = 0;
canvas.setAttribute('role', 'application');
canvas.setAttribute('aria-label', 'the tissue in 3D: drag on it to press; arrow keys orbit, + and - zoom, '
  + 'Enter presses at the centre (up and down arrows: deeper, shallower; Escape lifts); ? lists the keys');

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b1f27);
const camera = new THREE.PerspectiveCamera(40, viewW() / viewH(), 0.001, 10);
camera.up.set(0, 0, 1); // the models have z up (chest wall at z = 0, tissue above)
camera.position.set(0.12, -0.25, 0.2);

scene.add(new THREE.HemisphereLight(0xf2f4ff, 0x3a2a26, 0.9));
const key = new THREE.DirectionalLight(0xffffff, 2.2);
key.position.set(0.3, -0.4, 0.6);
scene.add(key);
const rim = new THREE.DirectionalLight(0xbfd4ff, 0.9);
rim.position.set(-0.5, 0.4, 0.3);
scene.add(rim);
scene.add(camera);
const headLight = new THREE.PointLight(0xffffff, 0.4, 0, 0);
camera.add(headLight);

const tissueMaterial = new THREE.MeshStandardMaterial({
  vertexColors: true, roughness: 0.55, metalness: 0.0, side: THREE.FrontSide,
});
let tissue = null; // THREE.Mesh
let base = null; // chest wall / fixed base plane
let outline = null; // the chest wall's outline (the base's rim)
let rest = null; // Float32Array (n*3) rest positions
let skinColours = null; // Float32Array (n*3) the anatomical colours
let grid = null;
let wallZ = 0; // the chest wall's plane (the lowest fixed node)
let home = null; // {target, position}: the view after a topology

const arrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 0.02, 0xffa030, 0.006, 0.004);
arrow.visible = false;
arrow.line.material.depthTest = false;
arrow.cone.material.depthTest = false;
arrow.renderOrder = 10;
scene.add(arrow);
// the fingertip: a sphere of the tool's true radius, translucent so the contact shows through
const tool = new THREE.Mesh(new THREE.SphereGeometry(1, 32, 20),
  new THREE.MeshStandardMaterial({ color: 0x40c0ff, roughness: 0.3, transparent: true, opacity: 0.45,
    depthWrite: false }));
tool.renderOrder = 11;
tool.visible = false;
scene.add(tool);

// Pointer handling is registered before OrbitControls so that a press on
// the tissue can switch the controls off before they see the event.
canvas.addEventListener('pointerdown', onPointerDown);
const controls = new OrbitControls(camera, canvas);
controls.enableDamping = true;
controls.dampingFactor = 0.12;
controls.maxPolarAngle = 0.5 * Math.PI - 0.02; // never below the target's level
controls.mouseButtons = { LEFT: THREE.MOUSE.ROTATE, MIDDLE: THREE.MOUSE.DOLLY, RIGHT: THREE.MOUSE.PAN };
controls.addEventListener('change', keepAboveWall);
canvas.addEventListener('pointermove', onPointerMove);
canvas.addEventListener('pointerup', onPointerUp);
canvas.addEventListener('pointercancel', onPointerUp);
canvas.addEventListener('contextmenu', (e) => e.preventDefault());

function onResize() {
  camera.aspect = viewW() / viewH();
  camera.updateProjectionMatrix();
  renderer.setSize(viewW(), viewH());
}
window.addEventListener('resize', onResize);

// the camera and what it orbits stay above the chest wall (no view from inside the body)
function keepAboveWall() {
  if (!tissue) return;
  if (controls.target.z < wallZ) controls.target.z = wallZ;
  if (camera.position.z < wallZ + ABOVE_WALL) camera.position.z = wallZ + ABOVE_WALL;
  hook.cameraZ = camera.position.z;
}

const SKIN = new THREE.Color(0xe8b59a);
const WALL = new THREE.Color(0x9c4b52);
const AREOLA = new THREE.Color(0xb9786a);
const NIPPLE = new THREE.Color(0x9a5a50);

function buildTissue(topo) {
  const n = topo.n;
  rest = new Float32Array(topo.rest);
  const geom = new THREE.BufferGeometry();
  const pos = new THREE.BufferAttribute(new Float32Array(rest), 3);
  pos.setUsage(THREE.DynamicDrawUsage);
  geom.setAttribute('position', pos);
  geom.setIndex(topo.triangles);
  let top = 0;
  for (let i = 1; i < n; i++) if (rest[3 * i + 2] > rest[3 * top + 2]) top = i;
  skinColours = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) {
    let c = topo.fixed[i] ? WALL : SKIN;
    if (topo.areola && topo.areola[i]) c = AREOLA;
    if (topo.areola && i === top) c = NIPPLE;
    skinColours[3 * i] = c.r; skinColours[3 * i + 1] = c.g; skinColours[3 * i + 2] = c.b;
  }
  const col = new THREE.BufferAttribute(new Float32Array(skinColours), 3);
  col.setUsage(THREE.DynamicDrawUsage);
  geom.setAttribute('color', col);
  geom.computeVertexNormals();
  geom.computeBoundingSphere();
  geom.computeBoundingBox();
  if (tissue) { scene.remove(tissue); tissue.geometry.dispose(); }
  tissue = new THREE.Mesh(geom, tissueMaterial);
  scene.add(tissue);

  // the fixed base: a plane under the fixed nodes (the chest wall for the breast)
  for (const o of [base, grid, outline]) if (o) { scene.remove(o); o.geometry.dispose(); }
  const bb = geom.boundingBox;
  const size = bb.getSize(new THREE.Vector3());
  const centre = bb.getCenter(new THREE.Vector3());
  let zf = Infinity;
  for (let i = 0; i < n; i++) if (topo.fixed[i]) zf = Math.min(zf, rest[3 * i + 2]);
  if (!Number.isFinite(zf)) zf = bb.min.z;
  wallZ = zf;
  hook.wallZ = zf;
  const span = 1.6 * Math.max(size.x, size.y, 1e-3);
  base = new THREE.Mesh(new THREE.PlaneGeometry(span, span),
    new THREE.MeshStandardMaterial({ color: 0x7a3f46, roughness: 0.9, side: THREE.DoubleSide,
      transparent: true, opacity: 0.85, polygonOffset: true, polygonOffsetFactor: 2, polygonOffsetUnits: 2 }));
  base.position.set(centre.x, centre.y, zf - 1e-4);
  scene.add(base);
  grid = new THREE.GridHelper(span, 16, 0xb06a72, 0x8a5058);
  grid.rotation.x = Math.PI / 2;
  grid.position.set(centre.x, centre.y, zf - 5e-5);
  scene.add(grid);
  outline = chestWallOutline(topo, n);
  scene.add(outline);

  // frame the model
  const r = geom.boundingSphere.radius;
  const target = new THREE.Vector3(centre.x, centre.y, zf + 0.35 * size.z);
  home = { target, position: target.clone().add(new THREE.Vector3(0.55, -1.9, 1.45).multiplyScalar(r * 1.7)), r };
  camera.near = r / 100; camera.far = r * 100;
  resetView();
  hook.n = n;
  hook.generation = topo.generation;
  hook.topologies += 1;
  $('h-nodes').textContent = n;
  $('h-model').textContent = topo.label;
  trainer.setRest(rest);
  pressRef = null;
  painted = 'skin';
}

// The rim where the tissue meets the fixed base: edges of triangles that
// have two fixed corners and a free one.
function chestWallOutline(topo, n) {
  const t = topo.triangles, f = topo.fixed;
  const pts = [];
  for (let k = 0; k < t.length; k += 3) {
    const c = [t[k], t[k + 1], t[k + 2]];
    const fixedCount = c.filter((i) => f[i]).length;
    if (fixedCount !== 2) continue;
    const [a, b] = c.filter((i) => f[i]);
    for (const i of [a, b]) pts.push(rest[3 * i], rest[3 * i + 1], rest[3 * i + 2] + 2e-4);
  }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.Float32BufferAttribute(pts, 3));
  const line = new THREE.LineSegments(g, new THREE.LineBasicMaterial({ color: 0xffe0b0 }));
  line.renderOrder = 5;
  return line;
}

function resetView() {
  if (!home) return;
  controls.target.copy(home.target);
  camera.position.copy(home.position);
  camera.updateProjectionMatrix();
  controls.update();
}

function topView() {
  if (!home) return;
  controls.target.copy(home.target);
  const d = home.position.distanceTo(home.target);
  camera.position.set(home.target.x, home.target.y - 0.02 * d, home.target.z + d);
  camera.updateProjectionMatrix();
  controls.update();
}

function screenOf(v) {
  const rect = canvas.getBoundingClientRect();
  const q = v.clone().project(camera);
  const x = rect.left + (q.x + 1) / 2 * rect.width, y = rect.top + (1 - q.y) / 2 * rect.height;
  // visible when the first tissue hit along the ray is (about) the point itself
  ndc.set(q.x, q.y);
  raycaster.setFromCamera(ndc, camera);
  const hit = tissue ? raycaster.intersectObject(tissue, false)[0] : null;
  const visible = !!hit && hit.point.distanceTo(v) < 0.004;
  return { x, y, visible };
}

// ---------------------------------------------------------------- WebSocket
let ws = null;
let positionsDirty = false;
let latestPositions = null;
let lastFrameT = 0;

function send(obj) {
  if (ws && ws.readyState === 1) { ws.send(JSON.stringify(obj)); return true; }
  showMsg('not connected: the message was not sent', 'error');
  return false;
}

function connect() {
  const url = (location.protocol === 'https:' ? 'wss://' : 'ws://') + location.host + '/ws';
  ws = new WebSocket(url);
  ws.binaryType = 'arraybuffer';
  ws.onopen = () => { hook.connected = true; setConn(true); };
  ws.onclose = () => {
    hook.connected = false; setConn(false);
    setTimeout(connect, 1000);
  };
  ws.onerror = () => {}; // onclose follows and reconnects
  ws.onmessage = (ev) => {
    if (typeof ev.data === 'string') onText(JSON.parse(ev.data));
    else onFrame(ev.data);
  };
}

function setConn(ok) {
  const el = $('conn');
  el.textContent = ok ? 'connected' : 'disconnected — retrying…';
  el.className = ok ? 'ok' : 'bad';
  if (!ok) {
    // nothing stays frozen silently: the page says so and takes no input it cannot send
    if (drag) endPress();
    hook.building = false;
    pending.clear(); // what was asked may never be answered: show what the server says on return
  }
  updateBanner();
  enableControls();
}

function updateBanner() {
  const b = $('banner');
  let text = '', cls = 'banner';
  if (!hook.connected) {
    text = 'Disconnected from the simulation — reconnecting every second. The view shows the last frame; '
      + 'the controls come back when the connection does.';
    cls += ' offline';
  } else if (hook.building) {
    text = 'Rebuilding the model… (a few seconds; the old model keeps running until then)';
  } else if (hook.connected && lastFrameT && performance.now() - lastFrameT > STALE_FRAMES_S * 1000) {
    text = `No frame for ${((performance.now() - lastFrameT) / 1000).toFixed(0)} s: the server is busy.`;
  } else if (hook.paused) {
    text = 'Paused: the body holds still (Space resumes, . steps it once). The fingertip still feels it.';
  }
  b.hidden = !text;
  b.textContent = text;
  b.className = cls;
}

function enableControls() {
  const live = hook.connected && !hook.building;
  $('c-all').disabled = !live;
  for (const id of ['t-new', 't-file']) $(id).disabled = !live;
  for (const id of ['t-reveal', 't-save', 't-end', 't-markmode']) {
    if (!live) $(id).disabled = true;
  }
  if (live && trainer.state) trainer.onCase(trainer.state);
}

function onText(m) {
  if (m.type === 'topology') buildTissue(m);
  else if (m.type === 'state') applyState(m);
  else if (m.type === 'building') {
    hook.building = m.active;
    updateBanner();
    enableControls();
    // what the page showed as the rebuild began (for the tests: a rebuild can end before they look)
    if (m.active) hook.buildingSeen = { banner: $('banner').hidden ? '' : $('banner').textContent,
      eDisabled: $('c-all').disabled, oE: $('o-E').textContent };
    if (!m.active && hook.state) applyState(hook.state);
  } else if (m.type === 'case') trainer.onCase(m);
  else if (m.type === 'case_file') trainer.onCaseFile(m);
  else if (m.type === 'error') {
    // a refused change: the controls go back to what the server runs
    pending.clear();
    if (hook.state) applyState(hook.state);
    hook.errors.push(m.message);
    if (hook.errors.length > 50) hook.errors.shift();
    showMsg(m.message, 'error');
  }
}

let streamCount = 0;
function onFrame(buf) {
  const dv = new DataView(buf);
  if (buf.byteLength < HEADER_BYTES || dv.getUint32(0, true) !== MAGIC) return;
  const counter = dv.getUint32(4, true);
  const n = dv.getUint32(8, true);
  const flags = dv.getUint32(12, true);
  if (!tissue || n !== hook.n || buf.byteLength !== HEADER_BYTES + 12 * n) return; // topology not yet matched
  ws.send('{"type":"ack"}'); // flow control: the server keeps at most two frames in flight
  lastFrameT = performance.now();
  hook.framesReceived += 1;
  streamCount += 1;
  takeFrame(counter, flags, buf);
}

function takeFrame(counter, flags, buf) {
  const f = new Float32Array(buf, 16, 15);
  hook.frameCounter = counter;
  hook.lastForce = [f[0], f[1], f[2]];
  hook.forceMagnitude = Math.hypot(f[0], f[1], f[2]);
  hook.contact = (flags & 1) === 1;
  hook.contactPoint = hook.contact ? [f[3], f[4], f[5]] : null;
  // a haptic device drives the tool (the page's own probe waits meanwhile)
  hook.remoteDevice = (flags & 2) === 2 ? [f[12], f[13], f[14]] : null;
  hook.stats = { rate_hz: f[6], step_median_us: f[7], step_p99_us: f[8],
    volume_deviation_percent: f[9], time: f[10], overruns: f[11] };
  latestPositions = new Float32Array(buf, HEADER_BYTES, 3 * hook.n);
  positionsDirty = true;
  recordForce();
}

function applyFrame() {
  const p = latestPositions;
  const attr = tissue.geometry.attributes.position;
  attr.array.set(p);
  attr.needsUpdate = true;
  tissue.geometry.computeVertexNormals();
  tissue.geometry.computeBoundingSphere();
  let sum = 0, dmax = 0, dsum = 0;
  const n = hook.n;
  for (let i = 0; i < n; i++) {
    const dx = p[3 * i] - rest[3 * i], dy = p[3 * i + 1] - rest[3 * i + 1], dz = p[3 * i + 2] - rest[3 * i + 2];
    const d = Math.sqrt(dx * dx + dy * dy + dz * dz);
    dsum += d; if (d > dmax) dmax = d;
    sum += p[3 * i] * 1.0 + p[3 * i + 1] * 2.0 + p[3 * i + 2] * 3.0;
  }
  hook.lastPositionsChecksum = sum;
  hook.maxDisplacement = dmax;
  hook.meanDisplacement = dsum / n;
  hook.framesApplied += 1;
  paintColours();
  trainer.update(p);

  // force arrow at the contact, pointing along the force on the device
  const F = hook.lastForce;
  const mag = hook.forceMagnitude;
  const r = tipRadius();
  if (hook.contact && mag > 1e-6) {
    const dir = new THREE.Vector3(F[0] / mag, F[1] / mag, F[2] / mag);
    arrow.position.set(...hook.contactPoint);
    arrow.setDirection(dir);
    const len = Math.min(Math.max(mag * FORCE_ARROW_M_PER_N, 0.008), 0.12);
    arrow.setLength(len, Math.min(0.3 * len, 0.012), Math.min(0.2 * len, 0.007));
    arrow.visible = true;
  } else arrow.visible = false;
  const centre = hook.remoteDevice || hook.device;
  if (centre) placeTool(centre, r);
  tool.scale.setScalar(r);
  tool.visible = !!centre;
  hook.toolCentre = tool.visible ? tool.position.toArray() : null;
  $('h-force').textContent = mag.toFixed(3);
  $('h-fvec').textContent = hook.contact
    ? `(${F[0].toFixed(3)}, ${F[1].toFixed(3)}, ${F[2].toFixed(3)}) N` : '(no contact)';
  $('h-depth').textContent = hook.depth === null ? '–' : (1000 * hook.depth).toFixed(1);
  const s = hook.stats;
  $('h-rate').textContent = s.rate_hz.toFixed(0);
  $('h-med').textContent = s.step_median_us.toFixed(0);
  $('h-p99').textContent = s.step_p99_us.toFixed(0);
  $('h-over').textContent = s.overruns.toFixed(0);
  $('h-vol').textContent = s.volume_deviation_percent.toFixed(2);
}

// ---------------------------------------------------------------- colour map
const COLOUR_MODES = ['skin', 'rest', 'press'];
let pressRef = null; // positions when the current press began ('press' mode)
let painted = 'skin'; // what the colour buffer holds

function paintColours() {
  const mode = hook.colourMode;
  const attr = tissue.geometry.attributes.color;
  const c = attr.array;
  if (mode === 'skin' || !latestPositions) {
    if (painted !== 'skin') { c.set(skinColours); attr.needsUpdate = true; painted = 'skin'; }
    return;
  }
  const p = latestPositions;
  const ref = mode === 'press' && pressRef && pressRef.length === p.length ? pressRef : (mode === 'press' ? p : rest);
  const n = hook.n;
  const d = new Float32Array(n);
  let dmax = 0;
  for (let i = 0; i < n; i++) {
    d[i] = Math.hypot(p[3 * i] - ref[3 * i], p[3 * i + 1] - ref[3 * i + 1], p[3 * i + 2] - ref[3 * i + 2]);
    if (d[i] > dmax) dmax = d[i];
  }
  const scaleMm = niceCeil(Math.max(1000 * dmax, 1)); // at least 1 mm full scale: rest noise stays dark
  for (let i = 0; i < n; i++) rampInto(1000 * d[i] / scaleMm, c, 3 * i);
  attr.needsUpdate = true;
  painted = mode;
  if (scaleMm !== hook.colourScaleMm) {
    hook.colourScaleMm = scaleMm;
    $('lg-1').textContent = `${+(scaleMm / 2).toPrecision(3)}`;
    $('lg-2').textContent = `${+scaleMm.toPrecision(3)} mm`;
  }
}

function setColourMode(mode) {
  hook.colourMode = mode;
  $('c-colour').value = mode;
  const titles = { skin: 'colour: skin (areola and nipple as landmarks; the outline is the chest wall)',
    rest: 'colour: displacement from rest, mm', press: 'colour: displacement by this press, mm' };
  $('legend-title').textContent = titles[mode];
  $('legend-bar').hidden = $('legend-ticks').hidden = mode === 'skin';
  hook.colourScaleMm = 0;
  if (tissue && latestPositions) paintColours();
}
$('c-colour').addEventListener('change', (e) => setColourMode(e.target.value));

// ---------------------------------------------------------------- force plots
const forceTrace = []; // [t s, |F| N]
function recordForce() {
  const t = performance.now() / 1000;
  forceTrace.push([t, hook.forceMagnitude]);
  while (forceTrace.length && forceTrace[0][0] < t - FORCE_WINDOW_S) forceTrace.shift();
  if (drag && hook.device) {
    hook.depth = pressDepth(hook.device);
    hook.pressTrace.push([1000 * Math.max(hook.depth, 0), hook.forceMagnitude]);
    if (hook.pressTrace.length > 2000) hook.pressTrace.shift();
  }
}

// How far the fingertip's lowest point lies below the rest surface where the
// press began, along the press direction, m.
function pressDepth(device) {
  const r = tipRadius();
  const c = new THREE.Vector3(...device);
  return c.addScaledVector(drag.inward, r).sub(drag.restPoint).dot(drag.inward);
}

let lastPlotT = 0;
function drawPlots() {
  const now = performance.now() / 1000;
  if (now - lastPlotT < 0.1 || $('plots').open === false) return;
  lastPlotT = now;
  const t0 = now - FORCE_WINDOW_S;
  drawSeries($('plot-time'), forceTrace, { x0: t0, xSpan: FORCE_WINDOW_S, yFloor: 0.05,
    xLabel: 'time (last 10 s)', yLabel: 'force N', xFmt: () => 'now', yFmt: (v) => v.toPrecision(2) });
  drawSeries($('plot-depth'), hook.pressTrace, { xFloor: 2, yFloor: 0.05, colour: '#6fb6ff',
    xLabel: 'depth mm', yLabel: 'force N', xFmt: (v) => `${v}`, yFmt: (v) => v.toPrecision(2) });
}

// ---------------------------------------------------------------- probe input
const raycaster = new THREE.Raycaster();
const ndc = new THREE.Vector2();
let drag = null; // {p0, inward, plane, pointerId, restPoint}

function rayAt(clientX, clientY) {
  const r = canvas.getBoundingClientRect();
  ndc.set(((clientX - r.left) / r.width) * 2 - 1, -((clientY - r.top) / r.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  return raycaster;
}

// the rest position of a hit on the deformed surface (the same barycentric point on the rest triangle)
function restPointOf(hit) {
  const f = hit.face;
  const pos = tissue.geometry.attributes.position;
  const tri = new THREE.Triangle(
    new THREE.Vector3().fromBufferAttribute(pos, f.a), new THREE.Vector3().fromBufferAttribute(pos, f.b),
    new THREE.Vector3().fromBufferAttribute(pos, f.c));
  const bary = tri.getBarycoord(hit.point, new THREE.Vector3());
  const out = new THREE.Vector3();
  for (const [w, i] of [[bary.x, f.a], [bary.y, f.b], [bary.z, f.c]]) {
    out.x += w * rest[3 * i]; out.y += w * rest[3 * i + 1]; out.z += w * rest[3 * i + 2];
  }
  return out;
}

function onPointerDown(ev) {
  if (ev.button !== 0 || ev.altKey || ev.ctrlKey || ev.metaKey || !tissue || !hook.connected) return;
  const hit = rayAt(ev.clientX, ev.clientY).intersectObject(tissue, false)[0];
  if (!hit) return; // orbit instead
  if (hook.markMode) {
    controls.enabled = false;
    const rp = restPointOf(hit);
    trainer.click([rp.x, rp.y, rp.z], ev.clientX, ev.clientY, camera, canvas.getBoundingClientRect());
    setTimeout(() => { controls.enabled = true; }, 0);
    return;
  }
  controls.enabled = false;
  beginPress(hit);
  drag.pointerId = ev.pointerId;
  canvas.setPointerCapture(ev.pointerId);
}

function beginPress(hit) {
  const normal = hit.face.normal.clone().transformDirection(tissue.matrixWorld);
  const viewDir = camera.getWorldDirection(new THREE.Vector3());
  // push against the surface normal, towards where the camera looks
  const inward = normal.clone().negate();
  if (inward.dot(viewDir) < 0.2) inward.copy(viewDir);
  const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(viewDir, hit.point);
  drag = { p0: hit.point.clone(), inward, plane, pointerId: null, restPoint: restPointOf(hit), push: 0 };
  hook.pressing = true;
  hook.pressTrace = [];
  pressRef = latestPositions ? new Float32Array(latestPositions) : null;
  sendProbe(hit.point);
}

function onPointerMove(ev) {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  const q = new THREE.Vector3();
  if (!rayAt(ev.clientX, ev.clientY).ray.intersectPlane(drag.plane, q)) return;
  const delta = q.sub(drag.p0);
  const push = Math.min(delta.length(), MAX_PUSH);
  const device = drag.p0.clone().addScaledVector(delta, LATERAL).addScaledVector(drag.inward, push);
  sendProbe(device);
}

function onPointerUp(ev) {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  endPress();
}

function endPress() {
  drag = null;
  controls.enabled = true;
  hook.pressing = false;
  tool.visible = false;
  hook.device = null;
  hook.depth = null;
  send({ type: 'release' });
}

// The fingertip is the engine's rigid sphere centred on the device point
// (docs/model.md §14); the contact keeps the surface nodes outside it. A
// frame can lag the hand (the solid steps at tens of hertz), so the sphere
// is drawn backed off along the press, by the least that leaves every
// drawn node outside it: where the tissue of this frame holds it, never
// sunk in. hook.toolLag is that back-off (m; about 0 once the loop caught up).
function placeTool(centre, r) {
  const c = new THREE.Vector3(...centre);
  const u = drag && !hook.remoteDevice ? drag.inward : new THREE.Vector3(0, 0, -1);
  const p = latestPositions;
  let s = 0;
  for (let i = 0; i < p.length; i += 3) {
    const wx = p[i] - c.x, wy = p[i + 1] - c.y, wz = p[i + 2] - c.z;
    const w2 = wx * wx + wy * wy + wz * wz;
    // inside for s in (-(w.u) - sqrt(D), -(w.u) + sqrt(D)), D = (w.u)^2 - |w|^2 + r^2:
    // backing off past every interval's upper end leaves every node outside
    const wu = wx * u.x + wy * u.y + wz * u.z;
    const disc = wu * wu - w2 + r * r;
    if (disc > 0) s = Math.max(s, -wu + Math.sqrt(disc));
  }
  tool.position.copy(c).addScaledVector(u, -s);
  hook.toolLag = s;
}

function tipRadius() { return (hook.state && hook.state.tip_radius) || 0.008; }

// The device is the centre of the fingertip sphere (docs/model.md §14): the
// point under the cursor is its tip, so the centre sits one radius behind it.
function sendProbe(tip) {
  const r = tipRadius();
  const p = drag ? tip.clone().addScaledVector(drag.inward, -r) : tip.clone();
  hook.device = [p.x, p.y, p.z];
  send({ type: 'probe', position: [p.x, p.y, p.z] });
}

// a screen point on the visible tissue near the top of the model (for tests and the help text)
function findSurfacePoint() {
  if (!tissue) return null;
  const r = canvas.getBoundingClientRect();
  const target = controls.target.clone();
  const v = target.clone().project(camera);
  let best = null;
  for (let dy = 0; dy <= 0.5 && !best; dy += 0.05) {
    for (const sy of [1, -1]) {
      ndc.set(v.x, v.y + sy * dy);
      raycaster.setFromCamera(ndc, camera);
      const hit = raycaster.intersectObject(tissue, false)[0];
      if (hit) { best = ndc.clone(); break; }
    }
  }
  if (!best) return null;
  return { x: r.left + (best.x + 1) / 2 * r.width, y: r.top + (1 - best.y) / 2 * r.height };
}
hook.findSurfacePoint = findSurfacePoint;

// ---------------------------------------------------------------- keyboard
function keyboardPress(deeper) {
  if (!drag) {
    const pt = findSurfacePoint();
    if (!pt) return;
    const hit = rayAt(pt.x, pt.y).intersectObject(tissue, false)[0];
    if (!hit) return;
    beginPress(hit);
    return;
  }
  drag.push = Math.min(Math.max(drag.push + deeper * KEY_PUSH_STEP, 0), MAX_PUSH);
  sendProbe(drag.p0.clone().addScaledVector(drag.inward, drag.push));
}

function orbit(dAzimuth, dPolar) {
  const off = camera.position.clone().sub(controls.target);
  const s = new THREE.Spherical().setFromCartesianCoords(off.x, off.z, -off.y); // z-up into three's y-up
  s.theta += dAzimuth;
  s.phi = Math.min(Math.max(s.phi + dPolar, 0.05), controls.maxPolarAngle);
  const v = new THREE.Vector3().setFromSpherical(s);
  camera.position.copy(controls.target).add(new THREE.Vector3(v.x, -v.z, v.y));
  controls.update();
}

function zoom(f) {
  const off = camera.position.clone().sub(controls.target).multiplyScalar(f);
  camera.position.copy(controls.target).add(off);
  controls.update();
}

canvas.addEventListener('keydown', (e) => {
  const step = 0.08;
  if (drag && drag.pointerId === null && (e.key === 'ArrowUp' || e.key === 'ArrowDown')) {
    keyboardPress(e.key === 'ArrowUp' ? 1 : -1);
  } else if (e.key === 'Enter') {
    if (drag && drag.pointerId === null) endPress(); else keyboardPress(0);
  } else if (e.key === 'Escape' && drag) endPress();
  else if (e.key === 'ArrowLeft') orbit(-step, 0);
  else if (e.key === 'ArrowRight') orbit(step, 0);
  else if (e.key === 'ArrowUp') orbit(0, -step);
  else if (e.key === 'ArrowDown') orbit(0, step);
  else if (e.key === '+' || e.key === '=') zoom(0.9);
  else if (e.key === '-') zoom(1 / 0.9);
  else return;
  e.preventDefault();
  e.stopPropagation();
});

function typing(e) {
  const t = e.target;
  return t && (t.tagName === 'INPUT' && !['checkbox', 'radio', 'range', 'button'].includes(t.type)
    || t.tagName === 'SELECT' || t.tagName === 'TEXTAREA');
}

window.addEventListener('keydown', (e) => {
  if (e.ctrlKey || e.metaKey || e.altKey || typing(e)) return;
  const k = e.key;
  if (k === ' ' && (e.target === canvas || e.target === document.body)) togglePause();
  else if (k === ' ') return; // space on a focused button clicks it
  else if (k === '.') stepFrame();
  else if (k === 'v' || k === 'V') resetView();
  else if (k === 't' || k === 'T') topView();
  else if (k === 'R') resetDefaults();
  else if (k === 'c' || k === 'C') setColourMode(COLOUR_MODES[(COLOUR_MODES.indexOf(hook.colourMode) + 1) % COLOUR_MODES.length]);
  else if (k === 'n' || k === 'N') { if (!$('t-new').disabled) trainer.newCase(); }
  else if (k === 'm' || k === 'M') trainer.toggleMarkMode();
  else if (k === 's' || k === 'S') trainer.reveal();
  else if (k === '?') toggleHelp();
  else if (k === 'Escape' && !$('help').hidden) toggleHelp();
  else return;
  e.preventDefault();
});

function toggleHelp() {
  const h = $('help');
  h.hidden = !h.hidden;
  if (!h.hidden) $('help-close').focus();
}
$('c-help').addEventListener('click', toggleHelp);
$('help-close').addEventListener('click', toggleHelp);

// ---------------------------------------------------------------- pause / step
function showPaused(on) {
  hook.paused = on;
  $('c-pause').setAttribute('aria-pressed', String(on));
  $('c-pause').textContent = on ? 'Resume' : 'Pause';
  $('c-step').disabled = !on;
  updateBanner();
}

// Pause holds the body on the server (the engine stops stepping it); Step
// advances it once. Every page sees the same body, so the state says.
function togglePause() {
  if (send({ type: 'pause', on: !hook.paused })) showPaused(!hook.paused);
}

function stepFrame() {
  if (hook.paused) send({ type: 'step' });
}
$('c-pause').addEventListener('click', togglePause);
$('c-step').addEventListener('click', stepFrame);
$('c-resetview').addEventListener('click', resetView);
$('c-topview').addEventListener('click', topView);

// ---------------------------------------------------------------- controls
const E = $('c-E'), NU = $('c-nu'), MASS = $('c-mass'), RADIUS = $('c-radius'), TIP = $('c-tip');
const showE = () => { $('o-E').textContent = Math.round(10 ** parseFloat(E.value)); };
const showNu = () => { $('o-nu').textContent = parseFloat(NU.value).toFixed(2); };
const showMass = () => { $('o-mass').textContent = parseFloat(MASS.value).toFixed(2); };
const showR = () => { $('o-radius').textContent = RADIUS.value; };
const showTip = () => { $('o-tip').textContent = TIP.value; };
// a slider the hand is moving is not reset by a state message; its label always shows its own value
let moving = null;
for (const [el, show] of [[E, showE], [NU, showNu], [MASS, showMass], [RADIUS, showR], [TIP, showTip]]) {
  el.addEventListener('input', () => { moving = el; show(); });
  el.addEventListener('change', () => { moving = null; });
}
// A control the page changed waits for a state that carries its new value
// (or an error): the state messages in flight, sent before the change took,
// must not flip it back.
const pending = new Map(); // state key -> [value, time asked]
const PENDING_MAX_MS = 120000;
function ask(msg, key, value) {
  if (send(msg)) pending.set(key, [value, performance.now()]);
}
function settled(key, v) {
  const p = pending.get(key);
  if (!p) return true;
  const same = typeof v === 'number' ? Math.abs(v - p[0]) <= 1e-9 * Math.max(1, Math.abs(v)) : v === p[0];
  if (same || performance.now() - p[1] > PENDING_MAX_MS) { pending.delete(key); return true; }
  return false;
}
E.addEventListener('change', () => { const v = Math.round(10 ** parseFloat(E.value)); ask({ type: 'material', E: v }, 'E', v); });
NU.addEventListener('change', () => { const v = parseFloat(NU.value); ask({ type: 'material', nu: v }, 'nu', v); });
MASS.addEventListener('change', () => { const v = parseFloat(MASS.value); ask({ type: 'material', mass: v }, 'mass', v); });
RADIUS.addEventListener('change', () => { const v = parseFloat(RADIUS.value) / 1000; ask({ type: 'radius', r: v }, 'radius', v); });
TIP.addEventListener('change', () => { const v = parseFloat(TIP.value) / 1000; ask({ type: 'tip_radius', r: v }, 'tip_radius', v); });
for (const id of ['c-schemesolid', 'c-schemeA', 'c-schemeB']) {
  $(id).addEventListener('change', (e) => ask({ type: 'scheme', scheme: e.target.value }, 'scheme', e.target.value));
}
$('c-weights').addEventListener('change', (e) => ask({ type: 'weights', mode: e.target.value }, 'weights', e.target.value));
$('c-gravity').addEventListener('change', (e) => ask({ type: 'gravity', on: e.target.checked }, 'gravity', e.target.checked));
$('c-model').addEventListener('change', (e) => ask({ type: 'model', name: e.target.value }, 'label', e.target.value));
function resetDefaults() { pending.clear(); send({ type: 'reset' }); }
$('c-reset').addEventListener('click', resetDefaults);
$('c-fixmode').addEventListener('change', (e) => {
  $('c-fixval').value = e.target.value === 'fraction' ? '0.1' : '0.0';
});
$('c-upload').addEventListener('click', upload);

function applyState(s) {
  hook.state = s;
  $('h-model').textContent = s.label;
  if (s.stats && typeof s.stats.paused === 'boolean' && s.stats.paused !== hook.paused) showPaused(s.stats.paused);
  if (hook.building) return; // the controls keep what was asked until the new model answers
  const set = (key, el, v, show) => { if (settled(key, s[key]) && el !== moving) el.value = v; show(); };
  set('E', E, Math.log10(s.E).toFixed(2), showE);
  if (E !== moving && !pending.has('E')) $('o-E').textContent = Math.round(s.E);
  set('nu', NU, s.nu, showNu);
  set('mass', MASS, s.mass, showMass);
  set('radius', RADIUS, Math.round(s.radius * 1000), showR);
  set('tip_radius', TIP, Math.round(s.tip_radius * 1000), showTip);
  if (settled('scheme', s.scheme)) $('c-scheme' + s.scheme).checked = true;
  if (settled('weights', s.weights)) $('c-weights').value = s.weights;
  if (settled('gravity', s.gravity)) $('c-gravity').checked = s.gravity;
  if (settled('label', s.label)) $('c-model').value = s.label === 'anatomical' || s.label === 'breast' ? s.label : 'other';
}

async function upload() {
  const file = $('c-file').files[0];
  if (!file) { showMsg('choose an STL, OBJ or PLY file first', 'error'); return; }
  const q = new URLSearchParams({ filename: file.name, fixed: $('c-fixmode').value, value: $('c-fixval').value });
  showMsg(`uploading ${file.name}…`, 'info');
  try {
    const r = await fetch('/upload?' + q, { method: 'POST', body: file });
    const j = await r.json();
    if (j.ok) showMsg(`loaded ${j.label}: ${j.n} nodes, ${j.fixed} fixed`, 'info');
    else showMsg(j.error, 'error');
  } catch (e) {
    showMsg('upload failed: ' + e, 'error');
  }
}

let msgTimer = null;
function showMsg(text, kind) {
  const el = $('msg');
  el.textContent = text;
  el.className = 'msg ' + kind;
  clearTimeout(msgTimer);
  // an error stays until the next message (a busy page may not look for a while); news fades
  if (kind !== 'error') msgTimer = setTimeout(() => { el.textContent = ''; }, 6000);
}

// ---------------------------------------------------------------- trainer
const trainer = new Trainer(scene, {
  send, showMsg, hook,
  // revealed: the skin turns translucent so the lumps show inside
  onReveal: (on) => {
    tissueMaterial.transparent = on;
    tissueMaterial.opacity = on ? 0.45 : 1.0;
    tissueMaterial.depthWrite = !on;
    tissueMaterial.needsUpdate = true;
  },
});

// a phone: the panels start folded so that the model shows
if (window.matchMedia('(max-width: 640px)').matches) {
  for (const d of document.querySelectorAll('details.panel')) d.open = false;
}

// ---------------------------------------------------------------- render loop
let frames = 0, lastFpsT = performance.now(), lastBannerT = 0;
function animate() {
  requestAnimationFrame(animate);
  if (positionsDirty && tissue) { positionsDirty = false; applyFrame(); }
  controls.update();
  renderer.render(scene, camera);
  drawPlots();
  frames += 1;
  const now = performance.now();
  if (now - lastBannerT > 500) { lastBannerT = now; updateBanner(); }
  if (now - lastFpsT >= 1000) {
    hook.fps = frames * 1000 / (now - lastFpsT);
    hook.streamFps = streamCount * 1000 / (now - lastFpsT);
    frames = 0; streamCount = 0; lastFpsT = now;
    $('h-fps').textContent = hook.fps.toFixed(0);
    $('h-sfps').textContent = hook.streamFps.toFixed(0);
  }
}

setColourMode('skin');
enableControls();
connect();
animate();
