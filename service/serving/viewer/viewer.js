// graspd viewer: plan a point-cloud file with this server's POST /v1/plan and draw the cloud and the
// grasps with three.js (vendored by scripts/vendor_three.sh; no CDN).
//
// The file goes to the server byte for byte (the binary-body form of POST /v1/plan, options in the
// query), so the grasps drawn are what any client gets. The page reads the file a second time
// only to draw its points; the server stays the judge of what is valid.
//
// window.graspdViewer holds the page's state for scripts and tests (read it, do not write it):
// state ("idle", "planning", "drawn" or "error"), error (the text shown), plan (the JSON response),
// pointCount (points drawn), graspColours ("#rrggbb" per drawn grasp, best first), scoreRange ({low, high}
// of the colour ramp).
// document.body.dataset.state mirrors state.

import * as THREE from './vendor/three.module.js';
import { OrbitControls } from './vendor/OrbitControls.js';

const PLAN_URL = new URL('../../v1/plan', import.meta.url);
const GRIPPER_URL = new URL('../gripper.json', import.meta.url);
const CONTENT_TYPES = { npy: 'application/x-npy', ply: 'application/x-ply', pcd: 'application/x-pcd' };
const BACKGROUND = 0x16181d;
// Score colour: hue from 0 (red, the lowest score shown) to 120 degrees (green, the highest), full
// saturation, lightness 0.5, in sRGB; the range is the shown grasps' scores, as `graspd plan --show`
// scales its colour bar. The points keep to violet..cyan (height) or blues, purples and greys
// (objects), so the two never share a colour.
const SCORE_HUE_MAX_DEG = 120;
const HEIGHT_HUE_LOW_DEG = 270;
const HEIGHT_HUE_HIGH_DEG = 180;
// Neighbouring ids far apart in hue.
const OBJECT_HUES_DEG = [200, 290, 245, 320, 185, 270, 225, 305, 215, 260];
const UNASSIGNED_COLOUR = new THREE.Color().setHSL(0, 0, 0.45, THREE.SRGBColorSpace);
// An object's points lie in its oriented box, grown by this much (m) for points on its faces.
const OBJECT_BOX_MARGIN_M = 0.004;
// The default view: above and in front of the cloud, as the synthetic scenes' default camera.
const VIEW_ELEVATION_DEG = 50;
const VIEW_AZIMUTH_DEG = 20;
const FOV_DEG = 45;
const VIEW_FILL = 0.8;

const ui = {
  file: document.getElementById('file'),
  options: document.getElementById('options'),
  apiKey: document.getElementById('api-key'),
  top: document.getElementById('top'),
  colourBy: document.getElementById('colour-by'),
  replan: document.getElementById('replan'),
  view: document.getElementById('view'),
  status: document.getElementById('status'),
  error: document.getElementById('error'),
  summary: document.getElementById('summary'),
  legend: document.getElementById('legend'),
  scoreLow: document.getElementById('score-low'),
  scoreHigh: document.getElementById('score-high'),
  grasps: document.getElementById('grasps'),
};

const viewer = { state: 'idle', error: '', plan: null, pointCount: 0, graspColours: [], scoreRange: null };
window.graspdViewer = viewer;

let grippers = null; // GET /viewer/gripper.json: {default, presets}
let lastUpload = null; // {bytes, name, kind, points, readError}
let planOptions = null; // the options the drawn plan was asked with (its gripper is drawn)

// ---------------------------------------------------------------- three.js scene

const renderer = new THREE.WebGLRenderer({ antialias: true });
renderer.setPixelRatio(window.devicePixelRatio || 1);
renderer.setClearColor(BACKGROUND);
ui.view.appendChild(renderer.domElement);
const scene = new THREE.Scene();
const camera = new THREE.PerspectiveCamera(FOV_DEG, 1, 0.001, 100);
camera.up.set(0, 0, 1);
camera.position.set(-1, 0, 1);
const controls = new OrbitControls(camera, renderer.domElement);
const drawn = new THREE.Group();
scene.add(drawn);

function render() {
  renderer.render(scene, camera);
}

function resize() {
  const width = Math.max(ui.view.clientWidth, 1);
  const height = Math.max(ui.view.clientHeight, 1);
  renderer.setSize(width, height, false);
  camera.aspect = width / height;
  camera.updateProjectionMatrix();
  render();
}

// Rendered on demand (a change of view or of what is drawn), not every frame: an idle page costs nothing.
controls.addEventListener('change', render);
new ResizeObserver(resize).observe(ui.view);

// ---------------------------------------------------------------- file reading (for drawing only)

function sniff(bytes, name) {
  const head = new TextDecoder('latin1').decode(bytes.subarray(0, 512));
  if (head.startsWith('\x93NUMPY')) return 'npy';
  if (head.startsWith('ply')) return 'ply';
  if (/^\s*(# ?\.PCD|VERSION|FIELDS)/.test(head)) return 'pcd';
  const suffix = (name || '').split('.').pop().toLowerCase();
  return suffix in CONTENT_TYPES ? suffix : 'npy';
}

const NPY_TYPES = { f4: 'Float32', f8: 'Float64', i1: 'Int8', u1: 'Uint8', i2: 'Int16', u2: 'Uint16',
  i4: 'Int32', u4: 'Uint32' };

function readNpy(bytes) {
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const major = bytes[6];
  const headerLength = major === 1 ? view.getUint16(8, true) : view.getUint32(8, true);
  const start = major === 1 ? 10 : 12;
  const header = new TextDecoder('latin1').decode(bytes.subarray(start, start + headerLength));
  const descr = /'descr':\s*'([<>|=])([a-z]\d)'/.exec(header);
  const shape = /'shape':\s*\((\d+),\s*(\d+)\)/.exec(header);
  if (!descr || !shape || /'fortran_order':\s*True/.test(header)) {
    throw new Error(`.npy header ${header.trim()} is not a C-order (N, 3) number array`);
  }
  const type = NPY_TYPES[descr[2]];
  if (!type || Number(shape[2]) !== 3) throw new Error(`.npy dtype ${descr[2]} or shape (${shape[1]}, ${shape[2]})`);
  const little = descr[1] !== '>';
  const size = Number(descr[2].slice(1));
  const count = Number(shape[1]) * 3;
  const get = view[`get${type}`].bind(view);
  const out = new Float32Array(count);
  const offset = start + headerLength;
  for (let i = 0; i < count; i++) out[i] = get(offset + i * size, little);
  return out;
}

const PLY_TYPES = { char: 'Int8', int8: 'Int8', uchar: 'Uint8', uint8: 'Uint8', short: 'Int16', int16: 'Int16',
  ushort: 'Uint16', uint16: 'Uint16', int: 'Int32', int32: 'Int32', uint: 'Uint32', uint32: 'Uint32',
  float: 'Float32', float32: 'Float32', double: 'Float64', float64: 'Float64' };
const TYPE_SIZES = { Int8: 1, Uint8: 1, Int16: 2, Uint16: 2, Int32: 4, Uint32: 4, Float32: 4, Float64: 8 };

function headerEnd(bytes, marker) {
  const text = new TextDecoder('latin1').decode(bytes.subarray(0, 65536));
  const at = text.indexOf(marker);
  if (at < 0) throw new Error(`no '${marker.trim()}' in the first 64 KiB`);
  return { text: text.slice(0, at), body: at + marker.length };
}

function readPly(bytes) {
  const { text, body } = headerEnd(bytes, 'end_header\n');
  let format = null;
  const elements = [];
  for (const line of text.split('\n')) {
    const parts = line.trim().split(/\s+/);
    if (parts[0] === 'format') format = parts[1];
    else if (parts[0] === 'element') elements.push({ name: parts[1], count: Number(parts[2]), props: [] });
    else if (parts[0] === 'property' && parts[1] !== 'list') {
      elements[elements.length - 1].props.push({ name: parts[2], type: PLY_TYPES[parts[1]] });
    } else if (parts[0] === 'property') throw new Error('list properties are not drawn');
  }
  const vertexAt = elements.findIndex((e) => e.name === 'vertex');
  if (vertexAt < 0) throw new Error("PLY without 'element vertex'");
  const vertex = elements[vertexAt];
  const index = ['x', 'y', 'z'].map((name) => vertex.props.findIndex((p) => p.name === name));
  if (index.includes(-1)) throw new Error('PLY vertex without x, y, z');
  const out = new Float32Array(vertex.count * 3);
  if (format === 'ascii') {
    const lines = new TextDecoder('latin1').decode(bytes.subarray(body)).split('\n').filter((l) => l.trim());
    const skip = elements.slice(0, vertexAt).reduce((n, e) => n + e.count, 0);
    for (let i = 0; i < vertex.count; i++) {
      const values = lines[skip + i].trim().split(/\s+/).map(Number);
      for (let k = 0; k < 3; k++) out[i * 3 + k] = values[index[k]];
    }
    return out;
  }
  if (format !== 'binary_little_endian' && format !== 'binary_big_endian') throw new Error(`PLY format ${format}`);
  const little = format === 'binary_little_endian';
  const rowSize = (e) => e.props.reduce((n, p) => n + TYPE_SIZES[p.type], 0);
  let offset = body + elements.slice(0, vertexAt).reduce((n, e) => n + e.count * rowSize(e), 0);
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  const offsets = [];
  let at = 0;
  for (const p of vertex.props) { offsets.push(at); at += TYPE_SIZES[p.type]; }
  for (let i = 0; i < vertex.count; i++, offset += at) {
    for (let k = 0; k < 3; k++) {
      const p = vertex.props[index[k]];
      out[i * 3 + k] = view[`get${p.type}`](offset + offsets[index[k]], little);
    }
  }
  return out;
}

function readPcd(bytes) {
  const match = /^DATA[ \t]+(\S+)[^\n]*(\n|$)/m.exec(new TextDecoder('latin1').decode(bytes.subarray(0, 65536)));
  if (!match) throw new Error("no 'DATA' line");
  const header = {};
  for (const line of match.input.slice(0, match.index).split('\n')) {
    const parts = line.trim().split(/\s+/);
    if (parts[0] && !parts[0].startsWith('#')) header[parts[0].toUpperCase()] = parts.slice(1);
  }
  const names = header.FIELDS;
  const sizes = (header.SIZE || names.map(() => '4')).map(Number);
  const types = header.TYPE || names.map(() => 'F');
  const counts = (header.COUNT || names.map(() => '1')).map(Number);
  const n = header.POINTS ? Number(header.POINTS[0]) : Number(header.WIDTH[0]) * Number((header.HEIGHT || ['1'])[0]);
  const index = ['x', 'y', 'z'].map((name) => names.indexOf(name));
  if (index.includes(-1)) throw new Error('PCD without x, y, z');
  const body = match.index + match[0].length;
  const out = new Float32Array(n * 3);
  const mode = match[1].toLowerCase();
  if (mode === 'ascii') {
    const starts = counts.map((_, i) => counts.slice(0, i).reduce((a, b) => a + b, 0));
    const lines = new TextDecoder('latin1').decode(bytes.subarray(body)).split('\n').filter((l) => l.trim());
    for (let i = 0; i < n; i++) {
      const values = lines[i].trim().split(/\s+/).map(Number);
      for (let k = 0; k < 3; k++) out[i * 3 + k] = values[starts[index[k]]];
    }
    return out;
  }
  if (mode !== 'binary') throw new Error(`PCD DATA ${mode}`);
  const kinds = { F: 'Float', U: 'Uint', I: 'Int' };
  const offsets = [];
  let row = 0;
  for (let i = 0; i < names.length; i++) { offsets.push(row); row += sizes[i] * counts[i]; }
  const view = new DataView(bytes.buffer, bytes.byteOffset, bytes.byteLength);
  for (let i = 0; i < n; i++) {
    for (let k = 0; k < 3; k++) {
      const f = index[k];
      out[i * 3 + k] = view[`get${kinds[types[f].toUpperCase()]}${sizes[f] * 8}`](body + i * row + offsets[f], true);
    }
  }
  return out;
}

function readPoints(bytes, kind) {
  return { npy: readNpy, ply: readPly, pcd: readPcd }[kind](bytes);
}

// ---------------------------------------------------------------- drawing

function scoreRange(grasps) {
  // The shown grasps' score range, widened a little when they are all equal (client/show.py score_norm).
  if (!grasps.length) return { low: 0, high: 1 };
  const scores = grasps.map((g) => g.score);
  let low = Math.min(...scores);
  let high = Math.max(...scores);
  if (high - low < 1e-6) { low -= 0.01; high += 0.01; }
  return { low, high };
}

function scoreColour(score, range) {
  const t = Math.min(Math.max((score - range.low) / (range.high - range.low), 0), 1);
  return new THREE.Color().setHSL((t * SCORE_HUE_MAX_DEG) / 360, 1, 0.5, THREE.SRGBColorSpace);
}

function supportFrame(plan) {
  // The support plane's unit normal (up) and offset, when the plan found one; else z up through 0.
  const p = plan && plan.support_plane;
  const norm = p ? Math.hypot(p.a, p.b, p.c) : 0;
  if (norm > 0.5) return { up: new THREE.Vector3(p.a, p.b, p.c).divideScalar(norm), d: p.d / norm };
  return { up: new THREE.Vector3(0, 0, 1), d: 0 };
}

function percentile(sorted, q) {
  return sorted[Math.min(sorted.length - 1, Math.max(0, Math.round(q * (sorted.length - 1))))];
}

function objectBoxes(plan) {
  return (plan.objects || []).map((o) => {
    const r = o.box.rotation; // row-major, columns = box axes
    const axes = [0, 1, 2].map((c) => new THREE.Vector3(r[c], r[3 + c], r[6 + c]));
    const half = [o.box.extent.x, o.box.extent.y, o.box.extent.z].map((e) => e / 2 + OBJECT_BOX_MARGIN_M);
    return { id: o.id, centre: new THREE.Vector3(o.box.center.x, o.box.center.y, o.box.center.z), axes, half };
  });
}

function pointColours(points, plan, colourBy) {
  const n = points.length / 3;
  const colours = new Float32Array(points.length);
  const colour = new THREE.Color();
  const p = new THREE.Vector3();
  if (colourBy === 'object') {
    const boxes = objectBoxes(plan);
    const offset = new THREE.Vector3();
    for (let i = 0; i < n; i++) {
      p.fromArray(points, i * 3);
      const box = boxes.find((b) => {
        offset.subVectors(p, b.centre);
        return b.axes.every((axis, k) => Math.abs(offset.dot(axis)) <= b.half[k]);
      });
      const hue = OBJECT_HUES_DEG[box ? box.id % OBJECT_HUES_DEG.length : 0];
      if (box) colour.setHSL(hue / 360, 0.65, 0.6, THREE.SRGBColorSpace);
      else colour.copy(UNASSIGNED_COLOUR);
      colour.toArray(colours, i * 3);
    }
    return colours;
  }
  const { up, d } = supportFrame(plan);
  const heights = new Float32Array(n);
  for (let i = 0; i < n; i++) heights[i] = p.fromArray(points, i * 3).dot(up) + d;
  // A few stray points must not flatten the ramp: it spans the 2nd to the 98th percentile.
  const sorted = Float32Array.from(heights).sort();
  const low = percentile(sorted, 0.02);
  const span = Math.max(percentile(sorted, 0.98) - low, 1e-6);
  for (let i = 0; i < n; i++) {
    const t = Math.min(Math.max((heights[i] - low) / span, 0), 1);
    const hue = HEIGHT_HUE_LOW_DEG + t * (HEIGHT_HUE_HIGH_DEG - HEIGHT_HUE_LOW_DEG);
    colour.setHSL(hue / 360, 0.75, 0.45 + 0.2 * t, THREE.SRGBColorSpace).toArray(colours, i * 3);
  }
  return colours;
}

function finitePoints(points) {
  const kept = [];
  for (let i = 0; i < points.length; i += 3) {
    if (Number.isFinite(points[i]) && Number.isFinite(points[i + 1]) && Number.isFinite(points[i + 2])) {
      kept.push(points[i], points[i + 1], points[i + 2]);
    }
  }
  return Float32Array.from(kept);
}

function gripperFor(plan, options) {
  // As client/formats.plan_gripper: what the server reports, else the request's preset and overrides,
  // else the server's default preset.
  const base = grippers.presets[grippers.default];
  if (plan.gripper && Object.keys(plan.gripper).length) return { ...base, ...plan.gripper };
  const requested = (options && options.gripper) || {};
  const preset = grippers.presets[requested.preset] || base;
  return { ...preset, ...(requested.geometry || {}) };
}

function outline(gripper, width) {
  // Closed loops in the grasp frame's closing plane (z = 0): the finger on -y, the finger on +y, the palm.
  const halfWidth = width / 2;
  const t = gripper.finger_thickness;
  const fingerBack = -gripper.finger_length;
  const palmBack = fingerBack - gripper.palm_depth;
  const rect = (x0, x1, y0, y1) => [[x0, y0], [x1, y0], [x1, y1], [x0, y1]];
  return [
    rect(fingerBack, 0, -halfWidth - t, -halfWidth),
    rect(fingerBack, 0, halfWidth, halfWidth + t),
    rect(palmBack, fingerBack, -gripper.palm_span / 2, gripper.palm_span / 2),
  ];
}

function graspSegments(grasps, gripper) {
  const positions = [];
  const colours = [];
  const hexes = [];
  const corner = new THREE.Vector3();
  const range = scoreRange(grasps);
  // Worst first, so where outlines overlap the better grasp is drawn over the worse one.
  for (const grasp of [...grasps].reverse()) {
    const r = grasp.rotation; // row-major, columns = approach, closing, z
    const basis = new THREE.Matrix4().set(r[0], r[1], r[2], grasp.position.x, r[3], r[4], r[5], grasp.position.y,
      r[6], r[7], r[8], grasp.position.z, 0, 0, 0, 1);
    const colour = scoreColour(grasp.score, range);
    hexes.unshift(`#${colour.getHexString()}`);
    for (const loop of outline(gripper, grasp.width)) {
      for (let k = 0; k < loop.length; k++) {
        for (const [x, y] of [loop[k], loop[(k + 1) % loop.length]]) {
          corner.set(x, y, 0).applyMatrix4(basis);
          positions.push(corner.x, corner.y, corner.z);
          colours.push(colour.r, colour.g, colour.b);
        }
      }
    }
  }
  return { positions, colours, hexes };
}

function clearDrawn() {
  for (const child of [...drawn.children]) {
    drawn.remove(child);
    child.geometry.dispose();
    child.material.dispose();
  }
}

function fitView(points, plan) {
  const box = new THREE.Box3();
  if (points.length) box.setFromArray(points);
  for (const g of plan.grasps) box.expandByPoint(new THREE.Vector3(g.position.x, g.position.y, g.position.z));
  if (box.isEmpty()) return;
  const sphere = box.getBoundingSphere(new THREE.Sphere());
  const radius = Math.max(sphere.radius, 0.05);
  const { up } = supportFrame(plan);
  // Seen from the -x side (a robot's base looks along +x), turned and tilted as VIEW_*.
  let ahead = new THREE.Vector3(1, 0, 0).projectOnPlane(up);
  if (ahead.lengthSq() < 1e-6) ahead = new THREE.Vector3(0, 1, 0).projectOnPlane(up);
  ahead.normalize().applyAxisAngle(up, THREE.MathUtils.degToRad(VIEW_AZIMUTH_DEG));
  const elevation = THREE.MathUtils.degToRad(VIEW_ELEVATION_DEG);
  // The sphere's radius fills most of the half-height of the view (a flat cloud's sphere is loose).
  const distance = (radius / Math.tan(THREE.MathUtils.degToRad(FOV_DEG) / 2)) * VIEW_FILL;
  const eye = sphere.center.clone()
    .addScaledVector(ahead, -distance * Math.cos(elevation))
    .addScaledVector(up, distance * Math.sin(elevation));
  camera.up.copy(up);
  camera.position.copy(eye);
  camera.near = distance / 100;
  camera.far = distance * 10;
  camera.updateProjectionMatrix();
  controls.target.copy(sphere.center);
  controls.update();
}

function draw(plan, points, fit) {
  clearDrawn();
  const colourBy = ui.colourBy.value;
  if (points.length) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.Float32BufferAttribute(points, 3));
    geometry.setAttribute('color', new THREE.Float32BufferAttribute(pointColours(points, plan, colourBy), 3));
    drawn.add(new THREE.Points(geometry, new THREE.PointsMaterial({ size: 2, sizeAttenuation: false,
      vertexColors: true })));
  }
  const top = Math.max(0, Math.floor(Number(ui.top.value) || 0));
  const shown = top > 0 ? plan.grasps.slice(0, top) : plan.grasps;
  const { positions, colours, hexes } = graspSegments(shown, gripperFor(plan, planOptions));
  if (positions.length) {
    const geometry = new THREE.BufferGeometry();
    geometry.setAttribute('position', new THREE.Float32BufferAttribute(positions, 3));
    geometry.setAttribute('color', new THREE.Float32BufferAttribute(colours, 3));
    drawn.add(new THREE.LineSegments(geometry, new THREE.LineBasicMaterial({ vertexColors: true })));
  }
  if (fit) fitView(points, plan);
  render();
  viewer.pointCount = points.length / 3;
  viewer.graspColours = hexes;
  viewer.scoreRange = scoreRange(shown);
  showGrasps(shown, hexes);
}

// ---------------------------------------------------------------- page text

function setState(state, text) {
  viewer.state = state;
  document.body.dataset.state = state;
  ui.status.textContent = text;
}

function showError(text) {
  viewer.error = text;
  ui.error.textContent = text;
  ui.error.hidden = false;
  setState('error', 'The plan failed; the server said:');
}

function clearError() {
  viewer.error = '';
  ui.error.textContent = '';
  ui.error.hidden = true;
}

function showSummary(plan, upload, drawNote) {
  const rows = [
    ['file', `${upload.name} (${upload.kind}, ${upload.bytes.length} bytes)`],
    ['points drawn', drawNote || String(upload.points.length / 3)],
    ['frame', plan.frame],
    ['objects', String(plan.objects.length)],
    ['grasps', String(plan.grasps.length)],
    ['plan time', plan.timings_ms && plan.timings_ms.total !== undefined ? `${plan.timings_ms.total.toFixed(0)} ms` : '-'],
    ['three.js', `r${THREE.REVISION}`],
  ];
  for (const w of plan.warnings || []) rows.push([`warning ${w.code}`, w.message]);
  ui.summary.replaceChildren(...rows.flatMap(([term, value]) => {
    const dt = document.createElement('dt');
    const dd = document.createElement('dd');
    dt.textContent = term;
    dd.textContent = value;
    return [dt, dd];
  }));
}

function showGrasps(grasps, hexes) {
  ui.legend.hidden = grasps.length === 0;
  const range = scoreRange(grasps);
  ui.scoreLow.textContent = `score ${range.low.toFixed(3)}`;
  ui.scoreHigh.textContent = range.high.toFixed(3);
  ui.grasps.replaceChildren(...grasps.map((g, i) => {
    const item = document.createElement('li');
    const swatch = document.createElement('span');
    swatch.className = 'swatch';
    swatch.style.backgroundColor = hexes[i];
    item.append(swatch, `score ${g.score.toFixed(3)}, width ${(g.width * 1000).toFixed(1)} mm, object ${g.object_id}`);
    return item;
  }));
}

function errorText(status, body) {
  // The server's error body is {"code", "field", "message", "detail"}; anything else is shown raw.
  try {
    const parsed = JSON.parse(body);
    if (parsed && typeof parsed === 'object' && 'code' in parsed && 'message' in parsed) {
      return `HTTP ${status} ${parsed.code}${parsed.field ? ` (field ${parsed.field})` : ''}: ${parsed.message}`;
    }
  } catch (_) {
    // not JSON: a proxy's page, say
  }
  return `HTTP ${status}: ${body.slice(0, 500)}`;
}

function currentOptions() {
  const text = ui.options.value.trim();
  if (!text) return null;
  return JSON.parse(text);
}

// ---------------------------------------------------------------- planning

async function plan(upload) {
  clearError();
  let options;
  try {
    options = currentOptions();
  } catch (exc) {
    showError(`options are not JSON: ${exc.message}`);
    return;
  }
  setState('planning', `Planning ${upload.name} on the server...`);
  ui.replan.disabled = true;
  const url = new URL(PLAN_URL);
  if (options) url.searchParams.set('options', JSON.stringify(options));
  const headers = { 'content-type': CONTENT_TYPES[upload.kind] };
  if (ui.apiKey.value) headers['x-api-key'] = ui.apiKey.value;
  try {
    const response = await fetch(url, { method: 'POST', headers, body: upload.bytes });
    const body = await response.text();
    if (!response.ok) {
      showError(errorText(response.status, body));
      return;
    }
    const result = JSON.parse(body);
    viewer.plan = result;
    planOptions = options;
    draw(result, upload.points, true);
    showSummary(result, upload, upload.readError && `none (${upload.readError})`);
    setState('drawn', `${result.grasps.length} grasps on ${result.objects.length} objects. Drag to orbit, `
      + 'wheel to zoom, right-drag to pan.');
  } catch (exc) {
    showError(`no answer from ${url.pathname}: ${exc.message}`);
  } finally {
    ui.replan.disabled = false;
  }
}

async function upload(file) {
  const bytes = new Uint8Array(await file.arrayBuffer());
  const kind = sniff(bytes, file.name);
  let points = new Float32Array(0);
  let readError = '';
  try {
    points = finitePoints(readPoints(bytes, kind));
  } catch (exc) {
    // The server may still read it (and will say what is wrong if not); only the points go undrawn.
    readError = `the page could not read the points: ${exc.message}`;
  }
  lastUpload = { bytes, name: file.name, kind, points, readError };
  await plan(lastUpload);
}

async function start() {
  resize();
  try {
    const response = await fetch(GRIPPER_URL);
    if (!response.ok) throw new Error(`HTTP ${response.status}`);
    grippers = await response.json();
  } catch (exc) {
    showError(`cannot load the gripper presets from ${GRIPPER_URL.pathname}: ${exc.message}`);
    return;
  }
  ui.file.addEventListener('change', () => {
    if (ui.file.files.length) upload(ui.file.files[0]);
  });
  ui.replan.addEventListener('click', () => {
    if (lastUpload) plan(lastUpload);
  });
  const redraw = () => {
    if (viewer.plan && lastUpload) draw(viewer.plan, lastUpload.points, false);
  };
  ui.top.addEventListener('change', redraw);
  ui.colourBy.addEventListener('change', redraw);
  setState('idle', ui.status.textContent);
}

start();
