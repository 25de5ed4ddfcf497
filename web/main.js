// volspring viewer: renders the streamed tissue, sends the probe and the controls.
// Binary frame layout: see python/volspring/apps/server/protocol.py (64-byte header, then float32 positions).
import * as THREE from 'three';
import { OrbitControls } from 'three/addons/controls/OrbitControls.js';

const HEADER_BYTES = 64;
const MAGIC = 0x46505356; // 'VSPF' read as little-endian uint32
const FORCE_ARROW_M_PER_N = 0.03; // arrow length per newton
const LATERAL = 0.35; // fraction of the drag that moves the probe sideways
const MAX_PUSH = 0.06; // metres

const $ = (id) => document.getElementById(id);

// ---------------------------------------------------------------- test / debug hook
const hook = {
  connected: false, framesReceived: 0, frameCounter: 0, lastForce: [0, 0, 0], forceMagnitude: 0,
  contact: false, contactPoint: null, lastPositionsChecksum: 0, maxDisplacement: 0, meanDisplacement: 0,
  fps: 0, streamFps: 0, n: 0, generation: 0, stats: {}, state: null, errors: [], pressing: false,
  device: null, topologies: 0,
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
};
let snap = null;
window.volspring = hook;

// ---------------------------------------------------------------- scene
const container = $('view');
const renderer = new THREE.WebGLRenderer({ antialias: true, preserveDrawingBuffer: true });
renderer.setPixelRatio(Math.min(window.devicePixelRatio, 1.5));
renderer.setSize(window.innerWidth, window.innerHeight);
renderer.outputColorSpace = THREE.SRGBColorSpace;
container.appendChild(renderer.domElement);

const scene = new THREE.Scene();
scene.background = new THREE.Color(0x1b1f27);
const camera = new THREE.PerspectiveCamera(40, window.innerWidth / window.innerHeight, 0.001, 10);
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
let rest = null; // Float32Array (n*3) rest positions
let grid = null;

const arrow = new THREE.ArrowHelper(new THREE.Vector3(0, 0, 1), new THREE.Vector3(), 0.02, 0xffa030, 0.006, 0.004);
arrow.visible = false;
arrow.line.material.depthTest = false;
arrow.cone.material.depthTest = false;
arrow.renderOrder = 10;
scene.add(arrow);
const probeDot = new THREE.Mesh(new THREE.SphereGeometry(0.0025, 16, 12),
  new THREE.MeshBasicMaterial({ color: 0x40c0ff, depthTest: false }));
probeDot.renderOrder = 11;
probeDot.visible = false;
scene.add(probeDot);

// Pointer handling is registered before OrbitControls so that a press on
// the tissue can switch the controls off before they see the event.
renderer.domElement.addEventListener('pointerdown', onPointerDown);
const controls = new OrbitControls(camera, renderer.domElement);
controls.enableDamping = true;
controls.dampingFactor = 0.12;
controls.mouseButtons = { LEFT: THREE.MOUSE.ROTATE, MIDDLE: THREE.MOUSE.DOLLY, RIGHT: THREE.MOUSE.PAN };
renderer.domElement.addEventListener('pointermove', onPointerMove);
renderer.domElement.addEventListener('pointerup', onPointerUp);
renderer.domElement.addEventListener('pointercancel', onPointerUp);
renderer.domElement.addEventListener('contextmenu', (e) => e.preventDefault());

window.addEventListener('resize', () => {
  camera.aspect = window.innerWidth / window.innerHeight;
  camera.updateProjectionMatrix();
  renderer.setSize(window.innerWidth, window.innerHeight);
});

const SKIN = new THREE.Color(0xe8b59a);
const WALL = new THREE.Color(0x9c4b52);

function buildTissue(topo) {
  const n = topo.n;
  rest = new Float32Array(topo.rest);
  const geom = new THREE.BufferGeometry();
  const pos = new THREE.BufferAttribute(new Float32Array(rest), 3);
  pos.setUsage(THREE.DynamicDrawUsage);
  geom.setAttribute('position', pos);
  geom.setIndex(topo.triangles);
  const col = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) {
    const c = topo.fixed[i] ? WALL : SKIN;
    col[3 * i] = c.r; col[3 * i + 1] = c.g; col[3 * i + 2] = c.b;
  }
  geom.setAttribute('color', new THREE.BufferAttribute(col, 3));
  geom.computeVertexNormals();
  geom.computeBoundingSphere();
  geom.computeBoundingBox();
  if (tissue) { scene.remove(tissue); tissue.geometry.dispose(); }
  tissue = new THREE.Mesh(geom, tissueMaterial);
  scene.add(tissue);

  // the fixed base: a plane under the fixed nodes (the chest wall for the breast)
  if (base) { scene.remove(base); base.geometry.dispose(); }
  if (grid) { scene.remove(grid); grid.geometry.dispose(); }
  const bb = geom.boundingBox;
  const size = bb.getSize(new THREE.Vector3());
  const centre = bb.getCenter(new THREE.Vector3());
  let zf = Infinity;
  for (let i = 0; i < n; i++) if (topo.fixed[i]) zf = Math.min(zf, rest[3 * i + 2]);
  if (!Number.isFinite(zf)) zf = bb.min.z;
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

  // frame the model
  const r = geom.boundingSphere.radius;
  const target = new THREE.Vector3(centre.x, centre.y, zf + 0.35 * size.z);
  controls.target.copy(target);
  camera.position.copy(target).add(new THREE.Vector3(0.55, -1.9, 1.45).multiplyScalar(r * 1.7));
  camera.near = r / 100; camera.far = r * 100;
  camera.updateProjectionMatrix();
  controls.update();
  hook.n = n;
  hook.generation = topo.generation;
  hook.topologies += 1;
  $('h-nodes').textContent = n;
  $('h-model').textContent = topo.label;
}

// ---------------------------------------------------------------- WebSocket
let ws = null;
let positionsDirty = false;
let latestPositions = null;

function send(obj) {
  if (ws && ws.readyState === 1) ws.send(JSON.stringify(obj));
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
}

function onText(m) {
  if (m.type === 'topology') buildTissue(m);
  else if (m.type === 'state') applyState(m);
  else if (m.type === 'error') {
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
  const f = new Float32Array(buf, 16, 12);
  hook.frameCounter = counter;
  hook.framesReceived += 1;
  streamCount += 1;
  hook.lastForce = [f[0], f[1], f[2]];
  hook.forceMagnitude = Math.hypot(f[0], f[1], f[2]);
  hook.contact = (flags & 1) === 1;
  hook.contactPoint = hook.contact ? [f[3], f[4], f[5]] : null;
  hook.stats = { rate_hz: f[6], step_median_us: f[7], step_p99_us: f[8],
    volume_deviation_percent: f[9], time: f[10], overruns: f[11] };
  latestPositions = new Float32Array(buf, HEADER_BYTES, 3 * n);
  positionsDirty = true;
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

  // force arrow at the contact, pointing along the force on the device
  const F = hook.lastForce;
  const mag = hook.forceMagnitude;
  if (hook.contact && mag > 1e-6) {
    arrow.position.set(...hook.contactPoint);
    arrow.setDirection(new THREE.Vector3(F[0] / mag, F[1] / mag, F[2] / mag));
    const len = Math.min(Math.max(mag * FORCE_ARROW_M_PER_N, 0.008), 0.12);
    arrow.setLength(len, Math.min(0.3 * len, 0.012), Math.min(0.2 * len, 0.007));
    arrow.visible = true;
  } else arrow.visible = false;
  $('h-force').textContent = mag.toFixed(3);
  $('h-fvec').textContent = hook.contact
    ? `(${F[0].toFixed(3)}, ${F[1].toFixed(3)}, ${F[2].toFixed(3)}) N` : '(no contact)';
  const s = hook.stats;
  $('h-rate').textContent = s.rate_hz.toFixed(0);
  $('h-med').textContent = s.step_median_us.toFixed(0);
  $('h-p99').textContent = s.step_p99_us.toFixed(0);
  $('h-over').textContent = s.overruns.toFixed(0);
  $('h-vol').textContent = s.volume_deviation_percent.toFixed(2);
}

// ---------------------------------------------------------------- probe input
const raycaster = new THREE.Raycaster();
const ndc = new THREE.Vector2();
let drag = null; // {p0, inward, plane, pointerId}

function rayAt(ev) {
  const r = renderer.domElement.getBoundingClientRect();
  ndc.set(((ev.clientX - r.left) / r.width) * 2 - 1, -((ev.clientY - r.top) / r.height) * 2 + 1);
  raycaster.setFromCamera(ndc, camera);
  return raycaster;
}

function onPointerDown(ev) {
  if (ev.button !== 0 || ev.altKey || ev.ctrlKey || ev.metaKey || !tissue) return;
  const hit = rayAt(ev).intersectObject(tissue, false)[0];
  if (!hit) return; // orbit instead
  controls.enabled = false;
  const normal = hit.face.normal.clone().transformDirection(tissue.matrixWorld);
  const viewDir = camera.getWorldDirection(new THREE.Vector3());
  // push against the surface normal, towards where the camera looks
  const inward = normal.clone().negate();
  if (inward.dot(viewDir) < 0.2) inward.copy(viewDir);
  const plane = new THREE.Plane().setFromNormalAndCoplanarPoint(viewDir, hit.point);
  drag = { p0: hit.point.clone(), inward, plane, pointerId: ev.pointerId };
  renderer.domElement.setPointerCapture(ev.pointerId);
  hook.pressing = true;
  sendProbe(hit.point);
}

function onPointerMove(ev) {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  const q = new THREE.Vector3();
  if (!rayAt(ev).ray.intersectPlane(drag.plane, q)) return;
  const delta = q.sub(drag.p0);
  const push = Math.min(delta.length(), MAX_PUSH);
  const device = drag.p0.clone().addScaledVector(delta, LATERAL).addScaledVector(drag.inward, push);
  sendProbe(device);
}

function onPointerUp(ev) {
  if (!drag || ev.pointerId !== drag.pointerId) return;
  drag = null;
  controls.enabled = true;
  hook.pressing = false;
  probeDot.visible = false;
  hook.device = null;
  send({ type: 'release' });
}

// The device is the centre of the fingertip sphere (docs/model.md §14): the
// point under the cursor is its tip, so the centre sits one radius behind it.
function sendProbe(tip) {
  const r = (hook.state && hook.state.tip_radius) || 0.008;
  const p = drag ? tip.clone().addScaledVector(drag.inward, -r) : tip.clone();
  probeDot.position.copy(p);
  probeDot.scale.setScalar(r / 0.0025);
  probeDot.visible = true;
  hook.device = [p.x, p.y, p.z];
  send({ type: 'probe', position: [p.x, p.y, p.z] });
}

// a screen point on the visible tissue near the top of the model (for tests and the help text)
function findSurfacePoint() {
  if (!tissue) return null;
  const r = renderer.domElement.getBoundingClientRect();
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

// ---------------------------------------------------------------- controls
const E = $('c-E'), NU = $('c-nu'), MASS = $('c-mass'), RADIUS = $('c-radius');
const showE = () => { $('o-E').textContent = Math.round(10 ** parseFloat(E.value)); };
const showNu = () => { $('o-nu').textContent = parseFloat(NU.value).toFixed(2); };
const showMass = () => { $('o-mass').textContent = parseFloat(MASS.value).toFixed(2); };
const showR = () => { $('o-radius').textContent = RADIUS.value; };
E.addEventListener('input', showE);
NU.addEventListener('input', showNu);
MASS.addEventListener('input', showMass);
RADIUS.addEventListener('input', showR);
E.addEventListener('change', () => send({ type: 'material', E: Math.round(10 ** parseFloat(E.value)) }));
NU.addEventListener('change', () => send({ type: 'material', nu: parseFloat(NU.value) }));
MASS.addEventListener('change', () => send({ type: 'material', mass: parseFloat(MASS.value) }));
RADIUS.addEventListener('change', () => send({ type: 'radius', r: parseFloat(RADIUS.value) / 1000 }));
for (const id of ['c-schemesolid', 'c-schemeA', 'c-schemeB']) {
  $(id).addEventListener('change', (e) => send({ type: 'scheme', scheme: e.target.value }));
}
$('c-weights').addEventListener('change', (e) => send({ type: 'weights', mode: e.target.value }));
$('c-gravity').addEventListener('change', (e) => send({ type: 'gravity', on: e.target.checked }));
$('c-reset').addEventListener('click', () => send({ type: 'reset' }));
$('c-fixmode').addEventListener('change', (e) => {
  $('c-fixval').value = e.target.value === 'fraction' ? '0.1' : '0.0';
});
$('c-upload').addEventListener('click', upload);

function applyState(s) {
  hook.state = s;
  const active = document.activeElement;
  const set = (el, v) => { if (el !== active) el.value = v; };
  set(E, Math.log10(s.E).toFixed(2)); showE();
  $('o-E').textContent = Math.round(s.E);
  set(NU, s.nu); showNu();
  set(MASS, s.mass); showMass();
  set(RADIUS, Math.round(s.radius * 1000)); showR();
  $('c-scheme' + s.scheme).checked = true;
  set($('c-weights'), s.weights);
  $('c-gravity').checked = s.gravity;
  $('h-model').textContent = s.label;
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
  msgTimer = setTimeout(() => { el.textContent = ''; }, kind === 'error' ? 12000 : 6000);
}

// ---------------------------------------------------------------- render loop
let frames = 0, lastFpsT = performance.now();
function animate() {
  requestAnimationFrame(animate);
  if (positionsDirty && tissue) { positionsDirty = false; applyFrame(); }
  controls.update();
  renderer.render(scene, camera);
  frames += 1;
  const now = performance.now();
  if (now - lastFpsT >= 1000) {
    hook.fps = frames * 1000 / (now - lastFpsT);
    hook.streamFps = streamCount * 1000 / (now - lastFpsT);
    frames = 0; streamCount = 0; lastFpsT = now;
    $('h-fps').textContent = hook.fps.toFixed(0);
    $('h-sfps').textContent = hook.streamFps.toFixed(0);
  }
}

connect();
animate();
