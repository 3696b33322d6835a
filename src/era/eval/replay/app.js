// ERA replay: the page's own script (inlined into replay.html by era.replay).
// Reads the embedded recordings, builds a three.js scene (z up, metres), and wires the slider,
// the timeline, the orbit control and the side panel. window.eraReplay exposes the state.

// three.js and the recordings' arrays travel gzip-compressed (base64): inflate them here
async function gunzip(b64) {
  const bin = atob(b64.trim());
  const bytes = new Uint8Array(bin.length);
  for (let i = 0; i < bin.length; i++) bytes[i] = bin.charCodeAt(i);
  const stream = new Blob([bytes]).stream().pipeThrough(new DecompressionStream('gzip'));
  return new Response(stream).arrayBuffer();
}
const threeSource = new TextDecoder().decode(await gunzip(document.getElementById('three-src').textContent));
const THREE = await import(URL.createObjectURL(new Blob([threeSource], {type: 'text/javascript'})));
const DATA = JSON.parse(document.getElementById('era-data').textContent);
const BLOB = await gunzip(DATA.blob);

// -- data ---------------------------------------------------------------------------------------

const TYPED = {f4: Float32Array, i1: Int8Array, u1: Uint8Array, i2: Int16Array, i4: Int32Array};
function decode(col) {  // a typed view on the inflated blob
  const Kind = TYPED[col.dtype];
  const n = col.shape.reduce((a, b) => a * b, 1);
  const out = new Kind(BLOB, col.offset, n);
  out.shape = col.shape;
  return out;
}

const RUN_COLOURS = ['#1565c0', '#8e24aa', '#00897b', '#6d4c41', '#3949ab'];
const TYPE_COLOURS = ['#e53935', '#fb8c00', '#757575', '#5d7a3a', '#5d7a3a'];
const OUTCOME = ['safe', 'warning', 'collision'];
const OUTCOME_COLOURS = ['#2e9e5b', '#e39b1b', '#d23b3b'];
const GHOST = '#d81b60';
const SOURCES = {0: 'expert', 1: 'online-self', 2: 'online-teacher', 3: 'online-oracle', 4: 'verified', 5: 'searched'};  // era.bank.SOURCE_NAMES
const TYPE_NAMES = DATA.type_names;
const TYPE_RADIUS = DATA.type_radius;

const runs = DATA.runs.map((r, i) => {
  const c = {};
  for (const [k, v] of Object.entries(r.columns)) c[k] = decode(v);
  return {name: r.name, meta: r.meta, T: r.steps, k: r.k, S: r.slots.length, slots: r.slots, c,
          colour: RUN_COLOURS[i % RUN_COLOURS.length]};
});
const Tmax = Math.max(...runs.map(r => r.T));
const dt = runs[0].meta.dt || 0.05;

const v3 = (a, i) => [a[3 * i], a[3 * i + 1], a[3 * i + 2]];
const norm = v => Math.hypot(v[0], v[1], v[2]);
const fmt = (x, d = 2) => (x === null || x === undefined || Number.isNaN(x)) ? '–'
  : (!Number.isFinite(x) ? (x > 0 ? '∞' : '−∞') : x.toFixed(d));
const esc = s => String(s).replace(/[&<>"]/g, ch => ({'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;'}[ch]));

// -- the 3-D scene ------------------------------------------------------------------------------

const view = document.getElementById('view');
const renderer = new THREE.WebGLRenderer({antialias: true, preserveDrawingBuffer: true});
renderer.setPixelRatio(Math.min(window.devicePixelRatio || 1, 2));
view.prepend(renderer.domElement);
renderer.domElement.tabIndex = 0;
const scene = new THREE.Scene();
scene.background = new THREE.Color('#dfe6ee');
const camera = new THREE.PerspectiveCamera(45, 1, 0.05, 3000);
camera.up.set(0, 0, 1);
scene.add(new THREE.HemisphereLight(0xffffff, 0x8899aa, 2.2));
const sun = new THREE.DirectionalLight(0xffffff, 1.6);
sun.position.set(30, -40, 80);
scene.add(sun);

// extent of everything that moves, for the ground and the grid
const lo = [Infinity, Infinity, 0], hi = [-Infinity, -Infinity, 1];
for (const r of runs) {
  for (const p of [r.meta.start, r.meta.goal]) for (let d = 0; d < 3; d++) { lo[d] = Math.min(lo[d], p[d]); hi[d] = Math.max(hi[d], p[d]); }
  const e = r.c.ego_pos;
  for (let i = 0; i < e.length; i += 3) for (let d = 0; d < 3; d++) { lo[d] = Math.min(lo[d], e[i + d]); hi[d] = Math.max(hi[d], e[i + d]); }
}
const centre = [(lo[0] + hi[0]) / 2, (lo[1] + hi[1]) / 2, (lo[2] + hi[2]) / 2];
const span = Math.ceil((Math.max(hi[0] - lo[0], hi[1] - lo[1]) + 40) / 10) * 10;
const gx = Math.round(centre[0] / 5) * 5, gy = Math.round(centre[1] / 5) * 5;

const world = new THREE.Group();
scene.add(world);
if (runs[0].meta.ground !== false) {
  const ground = new THREE.Mesh(new THREE.PlaneGeometry(span, span),
    new THREE.MeshLambertMaterial({color: '#cfd8c4', side: THREE.DoubleSide}));
  ground.position.set(gx, gy, -0.005);
  world.add(ground);
}
const grid = new THREE.GridHelper(span, span / 5, 0x8a9683, 0xaab3a4);
grid.rotation.x = Math.PI / 2;
grid.position.set(gx, gy, 0.0);
world.add(grid);

const goal = runs[0].meta.goal, start = runs[0].meta.start;
const goalMesh = new THREE.Mesh(new THREE.SphereGeometry(runs[0].meta.goal_radius || 2, 20, 14),
  new THREE.MeshBasicMaterial({color: '#2e7d32', wireframe: true, transparent: true, opacity: 0.45}));
goalMesh.position.set(...goal);
world.add(goalMesh);
const goalDot = new THREE.Mesh(new THREE.SphereGeometry(0.25, 12, 8), new THREE.MeshLambertMaterial({color: '#2e7d32'}));
goalDot.position.set(...goal);
world.add(goalDot);
const startMark = new THREE.Mesh(new THREE.BoxGeometry(0.5, 0.5, 0.5), new THREE.MeshLambertMaterial({color: '#455a64'}));
startMark.position.set(...start);
world.add(startMark);

const unitSphere = new THREE.SphereGeometry(1, 18, 12);
const typeMaterials = TYPE_COLOURS.map(c => new THREE.MeshLambertMaterial({color: c}));
const envelopeMaterials = OUTCOME_COLOURS.map(c => new THREE.MeshBasicMaterial({color: c, transparent: true, opacity: 0.16, depthWrite: false}));

function line(points, colour, opacity = 1) {
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(points, 3));
  return new THREE.Line(g, new THREE.LineBasicMaterial({color: colour, transparent: opacity < 1, opacity}));
}

for (const r of runs) {
  const g = new THREE.Group();
  r.group = g;
  scene.add(g);
  const path = r.c.ego_pos;
  g.add(line(path, r.colour, 0.3));
  r.travelled = line(path, r.colour);
  g.add(r.travelled);
  r.ego = new THREE.Mesh(unitSphere, new THREE.MeshLambertMaterial({color: r.colour}));
  r.ego.scale.setScalar(r.meta.ego_radius || 0.25);
  g.add(r.ego);
  // the warning envelope: the ego radius plus the warning distance, coloured by the step's outcome
  r.envelope = new THREE.Mesh(unitSphere, envelopeMaterials[0]);
  r.envelope.scale.setScalar((r.meta.ego_radius || 0.25) + (r.meta.warning_distance || 1));
  g.add(r.envelope);
  r.drop = line(new Float32Array(6), '#607080', 0.6);
  r.drop.frustumCulled = false;  // its vertices move every step: no stale bounding sphere
  g.add(r.drop);
  r.cmdArrow = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(), 1, 0x111111, 0.35, 0.2);
  r.nomArrow = new THREE.ArrowHelper(new THREE.Vector3(1, 0, 0), new THREE.Vector3(), 1, 0x2e9e5b, 0.35, 0.2);
  g.add(r.cmdArrow, r.nomArrow);
  r.meshes = [];
  for (let j = 0; j < r.S; j++) {
    const m = new THREE.Mesh(unitSphere, typeMaterials[0]);
    m.visible = false;
    r.meshes.push(m);
    g.add(m);
  }
  const dropPts = new Float32Array(r.S * 6);
  const dg = new THREE.BufferGeometry();
  dg.setAttribute('position', new THREE.BufferAttribute(dropPts, 3));
  r.drops = new THREE.LineSegments(dg, new THREE.LineBasicMaterial({color: '#8090a0', transparent: true, opacity: 0.5}));
  r.drops.frustumCulled = false;
  g.add(r.drops);
  r.beliefGroup = new THREE.Group();  // the world model's belief at the current state (updateBelief)
  r.beliefKey = null;
  g.add(r.beliefGroup);
}

// the stored scene of a selected entry, drawn around the ego of the focused run
const ghosts = new THREE.Group();
scene.add(ghosts);
const ghostMaterial = new THREE.MeshBasicMaterial({color: GHOST, wireframe: true, transparent: true, opacity: 0.8});

// -- the world model's belief (recordings of a tracked controller: the belief_* columns) -------------------
// At state s (the one decision s saw), each believed body at ego_pos[s] + rel_pos, its forecast path (relative
// to ego_pos[s] at the times meta.belief_times) with a ring of its uncertainty radius at each point, styled by
// its motion model; beside it, the true path of the world slot it was matched to over the same horizon (page.py
// belief_truth: belief_slot and belief_truth, the states the true path covers).

const MODEL_DASH = {cv: [0.3, 0.2], sway: null, turn: [0.07, 0.11], pursuit: [0.3, 0.08]};  // dash and gap (m); null: solid
const TRUE_PATH = '#263238';
const hasBelief = r => r.c.belief_offsets !== undefined;
const anyBelief = runs.some(hasBelief);
const ringGeometry = (() => {  // a unit circle in the horizontal plane, scaled to each uncertainty radius
  const n = 40, pts = new Float32Array(3 * n);
  for (let i = 0; i < n; i++) { pts[3 * i] = Math.cos(2 * Math.PI * i / n); pts[3 * i + 1] = Math.sin(2 * Math.PI * i / n); }
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(pts, 3));
  return g;
})();
const beliefMaterials = {
  body: TYPE_COLOURS.map(c => new THREE.MeshBasicMaterial({color: c, wireframe: true, transparent: true, opacity: 0.75})),
  ring: TYPE_COLOURS.map(c => new THREE.LineBasicMaterial({color: c, transparent: true, opacity: 0.6, depthWrite: false})),
  point: TYPE_COLOURS.map(c => new THREE.PointsMaterial({color: c, size: 5, sizeAttenuation: false})),
  path: {},  // by `${type}:${model}` (pathMaterial)
  truth: new THREE.LineBasicMaterial({color: TRUE_PATH, transparent: true, opacity: 0.9}),
  truthPoint: new THREE.PointsMaterial({color: TRUE_PATH, size: 4, sizeAttenuation: false}),
};

function pathMaterial(type, model) {  // the forecast line: the body's colour, dashed by its model
  const key = `${type}:${model}`, dash = MODEL_DASH[model];
  if (!beliefMaterials.path[key]) {
    beliefMaterials.path[key] = dash ? new THREE.LineDashedMaterial({color: TYPE_COLOURS[type], dashSize: dash[0], gapSize: dash[1]})
      : new THREE.LineBasicMaterial({color: TYPE_COLOURS[type]});
  }
  return beliefMaterials.path[key];
}

function points(list) {  // [[x, y, z], ...] as a geometry
  const g = new THREE.BufferGeometry();
  g.setAttribute('position', new THREE.BufferAttribute(Float32Array.from(list.flat()), 3));
  return g;
}

// The true centres of page slot j at states s .. s + n (n: belief_truth, cut where the slot was recycled).
function truePath(r, j, s, n) {
  const out = [];
  for (let u = s; u <= s + n; u++) out.push(v3(r.c.intr_pos, u * r.S + j));
  return out;
}

// Decision s's believed bodies (nearest first), in world coordinates, with the true path each then flew.
function believed(r, s) {
  if (!hasBelief(r) || s >= r.T) return [];
  const c = r.c, times = r.meta.belief_times || [], P = times.length, models = r.meta.belief_models || [];
  const step = r.meta.dt || dt, e = v3(c.ego_pos, s), add = q => [e[0] + q[0], e[1] + q[1], e[2] + q[2]];
  const out = [];
  for (let i = c.belief_offsets[s]; i < c.belief_offsets[s + 1]; i++) {
    const path = [], radii = [];
    for (let p = 0; p < P; p++) { path.push(add(v3(c.belief_path, i * P + p))); radii.push(c.belief_path_radius[i * P + p]); }
    const slot = c.belief_slot[i];
    const truth = slot >= 0 ? truePath(r, slot, s, c.belief_truth[i]) : null;
    const marks = truth ? times.map(t => truth[Math.round(t / step)]).filter(q => q !== undefined) : [];
    const miss = marks.length ? {t: times[marks.length - 1], m: norm(path[marks.length - 1].map((x, d) => x - marks[marks.length - 1][d]))} : null;
    out.push({index: i, type: c.belief_type[i], rel: v3(c.belief_rel_pos, i), at: add(v3(c.belief_rel_pos, i)),
              vel: v3(c.belief_rel_vel, i), track: c.belief_track[i], coasting: c.belief_coasting[i] === 1,
              model: models[c.belief_model[i]] || 'cv', terms: [c.belief_terms[2 * i], c.belief_terms[2 * i + 1]],
              radius: c.belief_radius[i], growth: c.belief_growth[i], path, radii, slot, truth, marks, miss});
  }
  return out;
}

// Redraw run r's belief layer for state s (only when the state or the toggle changed).
function updateBelief(r, s) {
  const key = state.belief ? s : -1;
  if (r.beliefKey === key) return;
  r.beliefKey = key;
  const g = r.beliefGroup;
  for (const o of g.children) if (o.geometry !== unitSphere && o.geometry !== ringGeometry) o.geometry.dispose();
  g.clear();
  if (!state.belief) return;
  for (const b of believed(r, s)) {
    const body = new THREE.Mesh(unitSphere, beliefMaterials.body[b.type]);
    body.scale.setScalar((TYPE_RADIUS[b.type] || 0.3) * 1.25);  // a cage around the true sphere where they agree
    body.position.set(...b.at);
    const forecast = new THREE.Line(points([b.at, ...b.path]), pathMaterial(b.type, b.model));
    if (MODEL_DASH[b.model]) forecast.computeLineDistances();
    g.add(body, forecast, new THREE.Points(points(b.path), beliefMaterials.point[b.type]));
    [[b.at, b.radius], ...b.path.map((q, p) => [q, b.radii[p]])].forEach(([q, radius]) => {
      if (!(radius > 0.005)) return;
      const ring = new THREE.LineLoop(ringGeometry, beliefMaterials.ring[b.type]);
      ring.position.set(...q);
      ring.scale.setScalar(radius);
      g.add(ring);
    });
    if (b.truth && b.truth.length > 1) g.add(new THREE.Line(points(b.truth), beliefMaterials.truth));
    if (b.marks.length) g.add(new THREE.Points(points(b.marks), beliefMaterials.truthPoint));
  }
  dirty = true;
}

// -- orbit control (drag: orbit, right-drag / shift-drag: pan, wheel: zoom) -------------------------

const dir0 = [goal[0] - start[0], goal[1] - start[1]];
const orbit = {target: new THREE.Vector3(...start), offset: new THREE.Vector3(), dist: 22,
               az: Math.atan2(dir0[1], dir0[0]) + Math.PI + 0.55, el: 0.5};
let drag = null;
const canvas = renderer.domElement;
canvas.addEventListener('contextmenu', e => e.preventDefault());
canvas.addEventListener('pointerdown', e => {
  drag = {x: e.clientX, y: e.clientY, pan: e.button === 2 || e.shiftKey};
  canvas.setPointerCapture(e.pointerId);
});
canvas.addEventListener('pointermove', e => {
  if (!drag) return;
  const dx = e.clientX - drag.x, dy = e.clientY - drag.y;
  drag.x = e.clientX; drag.y = e.clientY;
  if (drag.pan) {
    const s = orbit.dist * 0.0016;
    const right = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 0);
    const up = new THREE.Vector3().setFromMatrixColumn(camera.matrixWorld, 1);
    orbit.offset.addScaledVector(right, -dx * s).addScaledVector(up, dy * s);
  } else {
    orbit.az -= dx * 0.008;
    orbit.el = Math.min(1.55, Math.max(-0.2, orbit.el + dy * 0.008));
  }
  dirty = true;
});
canvas.addEventListener('pointerup', e => { drag = null; canvas.releasePointerCapture(e.pointerId); });
canvas.addEventListener('wheel', e => {
  e.preventDefault();
  orbit.dist = Math.min(600, Math.max(1.5, orbit.dist * Math.exp(e.deltaY * 0.0012)));
  dirty = true;
}, {passive: false});

function placeCamera(run = state.focus) {
  const r = runs[run];
  const s = Math.min(state.step, r.T);
  const base = state.follow ? new THREE.Vector3(...v3(r.c.ego_pos, s)) : new THREE.Vector3(...centre);
  orbit.target.copy(base).add(orbit.offset);
  const ce = Math.cos(orbit.el);
  camera.position.set(orbit.target.x + orbit.dist * ce * Math.cos(orbit.az),
                      orbit.target.y + orbit.dist * ce * Math.sin(orbit.az),
                      orbit.target.z + orbit.dist * Math.sin(orbit.el));
  camera.lookAt(orbit.target);
  camera.updateMatrixWorld();
}

// -- state and updates -------------------------------------------------------------------------------

const state = {step: 0, focus: 0, side: false, follow: true, playing: false, speed: 1, selected: null, belief: anyBelief};
let dirty = true;

function updateRun(r, t) {
  const s = Math.min(t, r.T);
  const c = r.c;
  const p = v3(c.ego_pos, s);
  r.ego.position.set(...p);
  r.envelope.position.set(...p);
  r.envelope.material = envelopeMaterials[s > 0 ? c.outcome[s - 1] : 0];
  r.travelled.geometry.setDrawRange(0, s + 1);
  const dp = r.drop.geometry.attributes.position;
  dp.array.set([p[0], p[1], p[2], p[0], p[1], 0]);
  dp.needsUpdate = true;
  const decided = s < r.T;
  r.cmdArrow.visible = r.nomArrow.visible = decided;
  if (decided) {
    for (const [arrow, key] of [[r.cmdArrow, 'command'], [r.nomArrow, 'nominal']]) {
      const v = v3(c[key], s), n = norm(v);
      arrow.position.set(...p);
      if (n > 1e-6) {
        arrow.setDirection(new THREE.Vector3(v[0] / n, v[1] / n, v[2] / n));
        arrow.setLength(Math.max(n, 0.3), 0.35, 0.2);
      } else arrow.visible = false;
    }
  }
  const drops = r.drops.geometry.attributes.position.array;
  for (let j = 0; j < r.S; j++) {
    const i = s * r.S + j, m = r.meshes[j];
    const on = c.active[i] === 1;
    m.visible = on;
    if (on) {
      const q = v3(c.intr_pos, i);
      m.position.set(...q);
      m.scale.setScalar(c.intr_radius[i]);
      m.material = typeMaterials[c.intr_type[i]] || typeMaterials[0];
      drops.set([q[0], q[1], q[2], q[0], q[1], 0], 6 * j);
    } else drops.fill(0, 6 * j, 6 * j + 6);
  }
  r.drops.geometry.attributes.position.needsUpdate = true;
  updateBelief(r, s);
}

function setStep(t) {
  t = Math.max(0, Math.min(Tmax, Math.round(t)));
  if (t !== state.step) state.selected = null;
  state.step = t;
  for (const r of runs) updateRun(r, t);
  slider.value = String(t);
  clock.textContent = `step ${t} / ${Tmax}   t = ${(t * dt).toFixed(2)} s`;
  updatePanel();
  drawTimeline();
  updateGhosts();
  api.step = t;
  dirty = true;
}

function visibility(only) {
  runs.forEach((r, i) => { r.group.visible = only === null || only === i; });
  // in the overlay, only the focused run's intruders are drawn (each run meets its own encounters)
  runs.forEach((r, i) => {
    const mine = only !== null || i === state.focus;
    r.meshes.forEach(m => { if (!mine) m.visible = false; });
    r.drops.visible = mine;
    r.beliefGroup.visible = mine && state.belief;
  });
}

function render() {
  const w = view.clientWidth, h = view.clientHeight;
  const size = renderer.getSize(new THREE.Vector2());
  if (size.x !== w || size.y !== h) renderer.setSize(w, h, false);
  for (const r of runs) updateRun(r, state.step);  // restores what an earlier layout hid
  placeCamera();
  const labels = document.getElementById('labels');
  labels.innerHTML = '';
  if (state.side && runs.length > 1) {
    renderer.setScissorTest(true);
    const n = runs.length, vw = Math.floor(w / n);
    runs.forEach((r, i) => {
      visibility(i);
      placeCamera(i);  // each view follows its own ego
      ghosts.visible = i === state.focus;
      renderer.setViewport(i * vw, 0, vw, h);
      renderer.setScissor(i * vw, 0, vw, h);
      camera.aspect = vw / Math.max(h, 1);
      camera.updateProjectionMatrix();
      renderer.render(scene, camera);
      const div = document.createElement('div');
      div.className = 'vlabel';
      div.style.left = `${i * vw + 8}px`;
      div.style.color = r.colour;
      div.textContent = r.name;
      labels.appendChild(div);
    });
    renderer.setScissorTest(false);
  } else {
    visibility(null);
    ghosts.visible = true;
    renderer.setViewport(0, 0, w, h);
    camera.aspect = w / Math.max(h, 1);
    camera.updateProjectionMatrix();
    renderer.render(scene, camera);
  }
  api.rendered += 1;
}

// -- the side panel ----------------------------------------------------------------------------------

const slider = document.getElementById('slider');
const clock = document.getElementById('clock');
slider.max = String(Tmax);
document.getElementById('title').textContent = DATA.title;

const runsDiv = document.getElementById('runs');
runs.forEach((r, i) => {
  const m = r.meta;
  const label = document.createElement('label');
  label.innerHTML = `<input type="radio" name="focus" value="${i}" ${i === 0 ? 'checked' : ''}> `
    + `<span class="sw" style="background:${r.colour}"></span>${esc(r.name)} `
    + `<span class="muted">(${m.reached ? 'reached' : 'not reached'}, ${r.T} steps)</span>`;
  label.querySelector('input').addEventListener('change', () => setFocus(i));
  runsDiv.appendChild(label);
});
const sideBox = document.getElementById('side');
sideBox.disabled = runs.length < 2;
sideBox.addEventListener('change', () => { state.side = sideBox.checked; api.layout = state.side ? 'side' : 'overlay'; dirty = true; });
const beliefBox = document.getElementById('belief');
beliefBox.checked = anyBelief;
beliefBox.disabled = !anyBelief;
beliefBox.addEventListener('change', () => setBelief(beliefBox.checked));
function setBelief(on) {
  state.belief = !!on && anyBelief;
  beliefBox.checked = state.belief;
  for (const r of runs) updateBelief(r, Math.min(state.step, r.T));
  api.beliefShown = state.belief;
  updatePanel();
  dirty = true;
}
const followBox = document.getElementById('follow');
followBox.addEventListener('change', () => { state.follow = followBox.checked; orbit.offset.set(0, 0, 0); if (!state.follow) orbit.dist = span * 0.9; else orbit.dist = 22; dirty = true; });

function setFocus(i) {
  state.focus = i;
  state.selected = null;
  api.focus = i;
  runsDiv.querySelectorAll('input')[i].checked = true;
  updatePanel();
  updateGhosts();
  drawTimeline();
  dirty = true;
}

const legend = document.getElementById('legend');
legend.innerHTML = runs.map(r => `<span class="sw" style="background:${r.colour}"></span>${esc(r.name)} (ego, path)`).join('<br>')
  + '<br>' + ['drone', 'bird', 'static'].map((n, i) => `<span class="sw" style="background:${TYPE_COLOURS[i]}"></span>${n}`).join(' ')
  + '<br><span class="sw" style="background:#2e7d32"></span>goal &nbsp;<span class="sw" style="background:#111"></span>command'
  + ' <span class="sw" style="background:#2e9e5b"></span>nominal (1 m per m/s)'
  + `<br><span class="sw" style="background:${OUTCOME_COLOURS[1]};opacity:.5"></span>warning envelope (safe / warning / collision)`
  + `<br><span class="sw" style="background:${GHOST}"></span>stored scene of the selected entry`
  + (anyBelief ? '<br>world model: ' + [['cv', '6 4'], ['sway', ''], ['turn', '2 3'], ['pursuit', '6 2']].map(([m, dash]) => dashSwatch('#555', dash) + m).join(' ')
    + ` forecast (the body's colour)<br><span class="sw" style="border:1.5px solid #555;background:none;width:8px;height:8px"></span>`
    + `its uncertainty radius, ${dashSwatch(TRUE_PATH, '')}the true path it flew` : '')
  + (runs.length > 1 ? '<br><span class="muted">overlay: the focused run\'s intruders' + (anyBelief ? ' and belief' : '') + '</span>' : '');

function dashSwatch(colour, dash) {  // a short line in the legend, dashed like a forecast of that model
  return `<svg width="20" height="8" style="margin-right:3px;vertical-align:0"><line x1="0" y1="4" x2="20" y2="4" stroke="${colour}" stroke-width="2"${dash ? ` stroke-dasharray="${dash}"` : ''}/></svg>`;
}

function decision(r, s) {
  const c = r.c, k = r.k;
  const cands = [];
  for (let j = 0; j < k; j++) {
    const i = s * k + j;
    if (c.cand_index[i] < 0) continue;
    cands.push({rank: j, index: c.cand_index[i], source: SOURCES[c.cand_source[i]] || 'unknown', episode: c.cand_episode[i],
                step: c.cand_step[i], distance: c.cand_distance[i], weight: c.cand_weight[i],
                used_weight: c.cand_used_weight[i], delta_v: c.cand_delta_v[i], accepted: c.cand_accepted[i] === 1,
                used: c.cand_used[i] === 1, cluster: c.cand_cluster[i], action: v3(c.cand_action, i),
                scene: c.cand_scene[i], reliability: c.cand_reliability[i], check: checkOf(c, i)});
  }
  return cands;
}

// era.retrieval.verify.BODY_NAMES by the recording's cand_contact_code; VERIFY_FLOWN by verify_flown
const CONTACT = {0: 'drone', 1: 'bird', 2: 'static obstacle', '-1': 'ground', '-2': 'ceiling'};
const FLOWN = {0: 'the fused action', 1: 'an entry', 2: 'a cluster', 3: 'the nominal', 4: 'a brake', '-1': 'the wide search'};

// What the forecast's check said of candidate slot i (null: no check recorded, or not checked).
function checkOf(c, i) {
  if (!c.cand_verified || c.cand_verified[i] !== 1) return null;
  if (c.cand_flown[i] === 1) return {flown: true, text: 'flew'};
  const t = c.cand_contact_s[i];
  if (Number.isFinite(t)) {
    return {flown: false, text: `passed over: contact with the ${CONTACT[c.cand_contact_code[i]] || 'body'} at `
      + `${fmt(c.cand_contact_range[i], 1)} m in ${fmt(t, 2)} s`};
  }
  return {flown: false, text: `predicted clearance ${fmt(c.cand_clearance[i], 2)} m`};
}

// The world model's terms of a believed body, as explain prints them.
function modelText(b) {
  if (b.model === 'sway') return `sway ${fmt(b.terms[0])} Hz, ${fmt(b.terms[1])} m`;
  if (b.model === 'turn') return `turn ${b.terms[0] >= 0 ? '+' : ''}${fmt(b.terms[0], 1)}°/s, ${b.terms[1] >= 0 ? '+' : ''}${fmt(b.terms[1])} m/s²`;
  return b.model;
}

function updateBeliefPanel(r, s) {
  const note = document.getElementById('beliefnote'), body = document.querySelector('#belief-table tbody');
  const list = believed(r, s);
  if (!hasBelief(r)) note.textContent = `${r.name} keeps no world model.`;
  else if (s >= r.T) note.textContent = 'no decision at the final state.';
  else if (!list.length) note.textContent = 'nothing believed: the list is empty.';
  else {
    note.textContent = `${list.length} bod${list.length === 1 ? 'y' : 'ies'} believed, nearest first (grey: coasting, not seen `
      + `this step); uncertainty: radius now (m) + growth (m/s); miss: the forecast against the true path at the latest `
      + `time it reaches${state.belief ? '' : ' (the layer is hidden)'}.`;
  }
  body.innerHTML = list.map((b, n) => `<tr class="${b.coasting ? 'rejected' : ''}"><td>${n}</td>`
    + `<td><span class="sw" style="background:${TYPE_COLOURS[b.type]}"></span>${TYPE_NAMES[b.type]}</td>`
    + `<td>${b.track < 0 ? 'untracked' : b.track}${b.coasting ? ' coasting' : ''}</td><td class="model">${esc(modelText(b))}</td>`
    + `<td>${fmt(norm(b.rel), 1)}</td><td>${fmt(b.radius)}+${fmt(b.growth)}</td>`
    + `<td>${b.miss ? `${fmt(b.miss.m)} at&nbsp;${fmt(b.miss.t, 1)}&nbsp;s` : (b.truth ? '–' : 'no match')}</td></tr>`).join('');
}

function eventsAt(r, s) {
  const o = r.c.event_offsets, ev = r.c.events, out = [];
  for (let i = o[s]; i < o[s + 1]; i++) out.push(Array.from(ev.subarray(7 * i, 7 * i + 7)));
  return out;
}

function storedScene(r, row) {
  const o = r.c.scene_offsets, ev = r.c.scene_events, out = [];
  for (let i = o[row]; i < o[row + 1]; i++) out.push(Array.from(ev.subarray(7 * i, 7 * i + 7)));
  return out;
}

function updatePanel() {
  const r = runs[state.focus], c = r.c;
  const s = Math.min(state.step, r.T);
  const decided = s < r.T;
  const outcome = s > 0 ? c.outcome[s - 1] : 0;
  const p = v3(c.ego_pos, s), g = r.meta.goal;
  const gd = Math.hypot(g[0] - p[0], g[1] - p[1], g[2] - p[2]);
  const events = decided ? eventsAt(r, s) : [];
  const flags = [];
  if (decided && c.forced_nearest[s]) flags.push('<b>forced nearest</b>: every candidate raised the energy; the nearest alone is used');
  if (decided && c.failsafe[s] >= 0) flags.push(`<b>failsafe</b>: ${esc((r.meta.failsafe_flags || [])[c.failsafe[s]] || 'acted')}`);
  if (decided && Number.isFinite(c.confidence[s])) flags.push(`confidence ${fmt(c.confidence[s], 3)}`);
  if (decided && Number.isFinite(c.latent_energy[s])) flags.push(`latent energy ‖z‖² ${fmt(c.latent_energy[s], 4)}`);
  document.getElementById('stepinfo').innerHTML =
    `<div><b>${esc(r.name)}</b> state ${s} of ${r.T}${state.step > r.T ? ' (its episode ended)' : ''}, `
    + `<span class="tag ${OUTCOME[outcome]}">${OUTCOME[outcome]}</span> `
    + `min surface distance ${s > 0 ? fmt(c.min_surface[s - 1]) : '–'} m</div>`
    + `<div>goal distance ${fmt(gd)} m, speed ${fmt(norm(v3(c.ego_vel, s)))} m/s, ${events.length} event(s) in E<sub>t</sub></div>`
    + flags.map(f => `<div>${f}</div>`).join('');
  const tbody = document.querySelector('#command tbody');
  if (!decided) {
    tbody.innerHTML = '<tr><td colspan="5" class="muted">final state: no decision</td></tr>';
  } else {
    const rows = [['nominal', v3(c.nominal, s)], ['+ residual', v3(c.residual, s)], ['= command', v3(c.command, s)]];
    tbody.innerHTML = rows.map(([n, v]) => `<tr><td>${n}</td><td>${fmt(v[0])}</td><td>${fmt(v[1])}</td><td>${fmt(v[2])}</td><td>${fmt(norm(v))}</td></tr>`).join('')
      + (r.meta.residual && r.meta.residual !== 'controller' ? '<tr><td colspan="5" class="muted">residual = command − nominal (the controller reports none)</td></tr>' : '')
      + '<tr><td colspan="5" class="muted">command = clip(nominal + residual, v<sub>max</sub>)</td></tr>';
  }
  const cands = decided ? decision(r, s) : [];
  const note = document.getElementById('candnote');
  if (r.k === 0) note.textContent = `${r.name} retrieves nothing (no knowledge bank).`;
  else if (!decided) note.textContent = 'no decision at the final state.';
  else if (!cands.length) note.textContent = 'no retrieval: the event list is empty, the nominal velocity is flown.';
  else {
    const checked = c.verify_flown && c.verify_flown[s] !== -2
      ? ` Forecast check: ${FLOWN[c.verify_flown[s]]} flew${c.verify_unsafe[s] ? ' (the fused action was predicted to make contact)' : ''}.` : '';
    note.textContent = `chosen cluster ${c.chosen_cluster[s]}; bold rows are used (w used sums to 1); grey rows were rejected by the filter. Click a row.${checked}`;
  }
  const body = document.querySelector('#cands tbody');
  body.innerHTML = cands.map(e => `<tr data-rank="${e.rank}" class="${e.used ? 'used' : ''} ${e.accepted ? '' : 'rejected'} ${state.selected && state.selected.rank === e.rank ? 'sel' : ''}">`
    + `<td>${e.rank}</td><td>${e.source}</td><td>${e.episode}</td><td>${e.step}</td><td>${fmt(e.distance, 3)}</td>`
    + `<td>${fmt(e.weight, 3)}</td><td>${e.used ? fmt(e.used_weight, 3) : '–'}</td><td>${fmt(e.delta_v, 4)}</td>`
    + `<td>${e.accepted ? '✓' : '✗'}</td><td>${e.cluster}</td><td class="check">${e.check ? e.check.text : '–'}</td></tr>`).join('');
  body.querySelectorAll('tr').forEach(tr => tr.addEventListener('click', () => select(Number(tr.dataset.rank))));
  updateBeliefPanel(r, s);
  drawScenes(r, s, events, cands);
}

function select(rank) {
  const r = runs[state.focus], s = Math.min(state.step, r.T);
  const e = s < r.T ? decision(r, s).find(x => x.rank === rank) : undefined;
  if (!e) { state.selected = null; api.selected = null; updatePanel(); updateGhosts(); return null; }
  const events = e.scene >= 0 ? storedScene(r, e.scene) : null;
  state.selected = {run: state.focus, step: s, rank, entry: e, events};
  api.selected = {run: state.focus, step: s, rank, index: e.index, source: e.source, episode: e.episode,
                  entry_step: e.step, found: events !== null, events: events ? events.length : 0};
  updatePanel();
  updateGhosts();
  dirty = true;
  return api.selected;
}

function updateGhosts() {
  while (ghosts.children.length) ghosts.remove(ghosts.children[0]);
  api.ghosts = 0;
  const sel = state.selected;
  if (!sel || !sel.events) return;
  const r = runs[sel.run], p = v3(r.c.ego_pos, sel.step);
  for (const ev of sel.events) {
    const type = Math.round(ev[0]);
    if (type >= 3) {  // a plane: its nearest point, as a flat disc
      const disc = new THREE.Mesh(new THREE.CircleGeometry(0.8, 24), ghostMaterial);
      disc.position.set(p[0] + ev[1], p[1] + ev[2], p[2] + ev[3]);
      ghosts.add(disc);
    } else {
      const m = new THREE.Mesh(unitSphere, ghostMaterial);
      m.scale.setScalar(TYPE_RADIUS[type] || 0.3);
      m.position.set(p[0] + ev[1], p[1] + ev[2], p[2] + ev[3]);
      ghosts.add(m);
      const rel = new THREE.Vector3(ev[4], ev[5], ev[6]);
      const n = rel.length();
      if (n > 1e-6) ghosts.add(new THREE.ArrowHelper(rel.clone().normalize(), m.position.clone(), n * 0.5, GHOST, 0.2, 0.12));
    }
    api.ghosts += 1;
  }
  dirty = true;
}

// two top-down panels in the ego frame: the current E_t and the selected entry's stored scene
const sceneCanvas = document.getElementById('scenes');
function drawScenes(r, s, events, cands) {
  const dpr = window.devicePixelRatio || 1;
  const W = sceneCanvas.clientWidth, H = sceneCanvas.clientHeight;
  sceneCanvas.width = W * dpr; sceneCanvas.height = H * dpr;
  const g = sceneCanvas.getContext('2d');
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.clearRect(0, 0, W, H);
  const sel = state.selected;
  const panels = [{title: 'current scene E_t', events, action: s < r.T ? v3(r.c.residual, s) : null, colour: '#111'}];
  if (sel && sel.events) {
    const e = sel.entry;
    panels.push({title: `stored: ${e.source} ep ${e.episode} step ${e.step}`, events: sel.events, action: e.action, colour: GHOST});
  } else if (sel) {
    panels.push({title: `${sel.entry.source} ep ${sel.entry.episode} step ${sel.entry.step}`, events: null, colour: GHOST});
  } else {
    panels.push({title: 'stored scene (click an entry)', events: null, colour: GHOST});
  }
  const pw = W / 2, R = 6;  // metres shown either side of the ego
  panels.forEach((panel, i) => {
    const x0 = i * pw, cx = x0 + pw / 2, cy = 18 + (H - 40) / 2, sc = Math.min(pw - 16, H - 44) / (2 * R);
    g.strokeStyle = '#dde'; g.lineWidth = 1;
    g.strokeRect(cx - R * sc, cy - R * sc, 2 * R * sc, 2 * R * sc);
    g.beginPath(); g.moveTo(cx - R * sc, cy); g.lineTo(cx + R * sc, cy); g.moveTo(cx, cy - R * sc); g.lineTo(cx, cy + R * sc); g.stroke();
    g.fillStyle = '#334'; g.font = '11px system-ui, sans-serif'; g.textAlign = 'center';
    g.fillText(panel.title, cx, 12);
    g.fillStyle = '#778'; g.font = '10px system-ui, sans-serif';
    g.fillText(`x (m) ±${R}`, cx, cy + R * sc + 12);
    g.save(); g.translate(cx - R * sc - 6, cy); g.rotate(-Math.PI / 2); g.fillText('y (m)', 0, 0); g.restore();
    g.fillStyle = '#223';
    g.beginPath(); g.arc(cx, cy, Math.max(2, (r.meta.ego_radius || 0.25) * sc), 0, 2 * Math.PI); g.fill();
    if (!panel.events) {
      g.fillStyle = '#99a'; g.font = '11px system-ui, sans-serif';
      g.fillText(sel ? 'scene not available' : '', cx, cy + 24);
      return;
    }
    const planes = [];
    for (const ev of panel.events) {
      const type = Math.round(ev[0]);
      if (type >= 3) { planes.push(`${TYPE_NAMES[type]} Δz ${fmt(ev[3], 1)} m`); continue; }
      const px = cx + ev[1] * sc, py = cy - ev[2] * sc;
      g.fillStyle = TYPE_COLOURS[type];
      g.beginPath(); g.arc(px, py, Math.max(2.5, (TYPE_RADIUS[type] || 0.3) * sc), 0, 2 * Math.PI); g.fill();
      g.strokeStyle = TYPE_COLOURS[type]; g.lineWidth = 1.2;
      g.beginPath(); g.moveTo(px, py); g.lineTo(px + ev[4] * 0.5 * sc, py - ev[5] * 0.5 * sc); g.stroke();
    }
    if (panel.action) {
      g.strokeStyle = panel.colour; g.lineWidth = 2;
      g.beginPath(); g.moveTo(cx, cy); g.lineTo(cx + panel.action[0] * sc, cy - panel.action[1] * sc); g.stroke();
    }
    g.fillStyle = '#556'; g.font = '10px system-ui, sans-serif';
    planes.forEach((t, j) => g.fillText(t, cx, cy + R * sc - 4 - 11 * j));
  });
  g.fillStyle = '#778'; g.font = '10px system-ui, sans-serif'; g.textAlign = 'left';
  g.fillText('intruder lines: 0.5 s of relative velocity; ego line: residual / action (1 m per m/s)', 4, H - 2);
}

// -- the timeline ----------------------------------------------------------------------------------

const timeline = document.getElementById('timeline');
function drawTimeline() {
  const dpr = window.devicePixelRatio || 1;
  const W = timeline.clientWidth, H = timeline.clientHeight;
  if (!W) return;
  timeline.width = W * dpr; timeline.height = H * dpr;
  const g = timeline.getContext('2d');
  g.setTransform(dpr, 0, 0, dpr, 0, 0);
  g.fillStyle = '#f3f5f8'; g.fillRect(0, 0, W, H);
  const left = 70, right = W - 6, n = runs.length, rh = (H - 12) / n;
  const x = t => left + (right - left) * (Tmax ? t / Tmax : 0);
  runs.forEach((r, i) => {
    const y0 = i * rh;
    g.fillStyle = i === state.focus ? '#e6ecf6' : '#eef1f5';
    g.fillRect(left, y0 + 1, x(r.T) - left, rh - 2);
    for (let t = 0; t < r.T; t++) {
      const o = r.c.outcome[t];
      if (o > 0) { g.fillStyle = OUTCOME_COLOURS[o]; g.fillRect(x(t + 1) - 0.5, y0 + 1, Math.max(1, x(1) - x(0)), rh - 2); }
      if (r.c.forced_nearest[t]) { g.fillStyle = '#7b1fa2'; g.fillRect(x(t), y0 + rh - 5, Math.max(1, x(1) - x(0)), 4); }
    }
    g.fillStyle = r.colour; g.font = '11px system-ui, sans-serif'; g.textAlign = 'right';
    g.fillText(r.name.slice(0, 11), left - 4, y0 + rh / 2 + 4);
  });
  g.fillStyle = '#111'; g.fillRect(x(state.step) - 1, 0, 2, H - 12);
  g.font = '10px system-ui, sans-serif'; g.textAlign = 'left';
  let lx = left;
  for (const [label, colour] of [['warning', OUTCOME_COLOURS[1]], ['collision', OUTCOME_COLOURS[2]], ['forced nearest', '#7b1fa2']]) {
    g.fillStyle = colour; g.fillRect(lx, H - 9, 8, 8); g.fillStyle = '#445'; g.fillText(label, lx + 11, H - 1); lx += 70;
  }
  g.textAlign = 'right'; g.fillStyle = '#445';
  g.fillText(`step (dt = ${dt} s)`, right, H - 1);
}
function seek(e) {
  const rect = timeline.getBoundingClientRect();
  const left = 70, right = rect.width - 6;
  setStep(((e.clientX - rect.left - left) / (right - left)) * Tmax);
}
let seeking = false;
timeline.addEventListener('pointerdown', e => { seeking = true; seek(e); });
window.addEventListener('pointermove', e => { if (seeking) seek(e); });
window.addEventListener('pointerup', () => { seeking = false; });

// -- playback ------------------------------------------------------------------------------------------

const playBtn = document.getElementById('play');
function play() { if (state.step >= Tmax) setStep(0); state.playing = true; api.playing = true; playBtn.innerHTML = '&#10074;&#10074; pause'; }
function pause() { state.playing = false; api.playing = false; playBtn.innerHTML = '&#9654; play'; }
playBtn.addEventListener('click', () => (state.playing ? pause() : play()));
document.getElementById('speed').addEventListener('change', e => { state.speed = Number(e.target.value); });
slider.addEventListener('input', () => setStep(Number(slider.value)));
window.addEventListener('keydown', e => {
  if (e.target && e.target.tagName === 'INPUT' && e.target.type === 'range') return;
  if (e.code === 'Space') { e.preventDefault(); state.playing ? pause() : play(); }
  if (e.code === 'ArrowRight') setStep(state.step + 1);
  if (e.code === 'ArrowLeft') setStep(state.step - 1);
});
new ResizeObserver(() => { dirty = true; }).observe(view);

let last = null, carry = 0;
function frame(now) {
  if (state.playing) {
    if (last !== null) {
      carry += ((now - last) / 1000) * state.speed / dt;
      const n = Math.floor(carry);
      if (n > 0) { carry -= n; setStep(state.step + n); if (state.step >= Tmax) pause(); }
    }
    last = now;
  } else { last = null; carry = 0; }
  if (dirty) { dirty = false; render(); }
  requestAnimationFrame(frame);
}

// -- the state a test (or a curious user) can read --------------------------------------------------------

const api = {
  ready: false, step: 0, steps: Tmax, runs: runs.map(r => r.name), focus: 0, playing: false, layout: 'overlay',
  selected: null, ghosts: 0, rendered: 0, beliefShown: anyBelief,
  setStep: t => { setStep(t); render(); return api.step; },
  play, pause, setFocus, setLayout: side => { sideBox.checked = !!side; state.side = !!side && runs.length > 1; api.layout = state.side ? 'side' : 'overlay'; render(); },
  select: rank => { const out = select(rank); render(); return out; },
  candidates: () => { const r = runs[state.focus], s = Math.min(state.step, r.T); return s < r.T ? decision(r, s) : []; },
  intruder: (run, slot) => { const m = runs[run].meshes[slot]; return {x: m.position.x, y: m.position.y, z: m.position.z, visible: m.visible, radius: m.scale.x}; },
  ego: run => { const m = runs[run].ego; return {x: m.position.x, y: m.position.y, z: m.position.z}; },
  activeSlots: (run, t) => { const r = runs[run], s = Math.min(t, r.T), out = []; for (let j = 0; j < r.S; j++) if (r.c.active[s * r.S + j]) out.push(j); return out; },
  retrievingSteps: run => { const r = runs[run], out = []; for (let t = 0; t < r.T; t++) if (r.c.retrieved[t]) out.push(t); return out; },
  // steps where the forecast's check passed over an entry predicted to make contact (a verified ERA)
  // the world model's belief: the steps where run believed something, and what its layer draws now
  beliefSteps: run => { const r = runs[run], out = []; if (hasBelief(r)) for (let t = 0; t < r.T; t++) if (r.c.belief_offsets[t + 1] > r.c.belief_offsets[t]) out.push(t); return out; },
  belief: run => {
    const r = runs[run], list = believed(r, Math.min(state.step, r.T));
    return {shown: state.belief && r.beliefGroup.visible, objects: r.beliefGroup.children.length, bodies: list.length,
            matched: list.filter(b => b.truth).length,
            rows: list.map(b => ({type: TYPE_NAMES[b.type], track: b.track, model: b.model, at: b.at, path: b.path,
                                  radii: b.radii, truth: b.truth ? b.truth.length : 0, miss: b.miss}))};
  },
  setBelief: on => { setBelief(on); render(); return state.belief; },
  contactSteps: run => {
    const r = runs[run], c = r.c, out = [];
    if (!c.cand_verified) return out;
    for (let t = 0; t < r.T; t++) {
      for (let j = 0; j < r.k; j++) {
        const i = t * r.k + j;
        if (c.cand_verified[i] === 1 && c.cand_flown[i] === 0 && Number.isFinite(c.cand_contact_s[i])) { out.push(t); break; }
      }
    }
    return out;
  },
};
window.eraReplay = api;

// start at the first step where something happened (a collision, a warning, a forced nearest), else 0
function firstInteresting(r) {
  for (let t = 0; t < r.T; t++) if (r.c.outcome[t] > 0) return Math.max(0, t - 10);
  for (let t = 0; t < r.T; t++) if (r.c.forced_nearest[t]) return t;
  for (let t = 0; t < r.T; t++) if (r.c.retrieved[t]) return t;
  return 0;
}
setStep(0);
setStep(Math.min(...runs.map(firstInteresting)));
render();
api.ready = true;
requestAnimationFrame(frame);
