'use strict';
// The pedcast scene viewer. It talks to the server only through the public API (GET /v1/models, GET /v1/synth,
// POST /v1/predict) with relative URLs, so it works wherever the page is served from, a load balancer included.

const SVGNS = 'http://www.w3.org/2000/svg';
const DT = 0.4;
const PRED_LEN = 12;
const HISTORY_S = 2.8;
// The server treats times this close as the same instant (validate.rs TIME_EPS).
const TIME_EPS = 1e-4;
const COORD_LIMIT_M = 1e5;
const VEHICLE_LEN = 4.5;
const VEHICLE_WID = 1.9;

const $ = (id) => document.getElementById(id);
// Modes asked for when the page draws them (`output.modes`, at most the samples).
const MODES = 6;
const KEY_STORE = 'pedcast-api-key';

/** `fetch` with the API key of the field, when there is one (`Authorization: Bearer`). */
function apiFetch(url, options = {}) {
  const key = $('api-key').value.trim();
  if (!key) return fetch(url, options);
  return fetch(url, Object.assign({}, options, { headers: Object.assign({}, options.headers || {}, { authorization: `Bearer ${key}` }) }));
}
const EXAMPLES = JSON.parse($('examples').textContent);

const state = {
  models: [],
  defaultModel: '',
  text: '',
  scene: null, // the parsed JSON when it parses
  shape: null, // tracks and times when it looks like a scene
  t0Index: -1,
  results: [], // [{slot: 'a'|'b', forecast, ms}]
  horizon: PRED_LEN,
  generation: 0,
  pending: 0,
  predictions: 0,
  failed: false,
  view: { s: 10, tx: 0, ty: 0 },
  userMoved: false,
  plans: [], // the vehicles' plans sent with every prediction (#plans-text)
  drawing: null, // {points: [[x, y], …]} while a plan is being drawn
  alternatives: null, // {vehicle, paths} sent with every prediction (#alternatives-text)
  shown: -1, // the alternative whose forecast is drawn (-1: the request's own plans)
};

// ---------------------------------------------------------------------------------------------- helpers

function el(name, attrs, parent) {
  const e = document.createElementNS(SVGNS, name);
  for (const k in attrs) e.setAttribute(k, attrs[k]);
  if (parent) parent.appendChild(e);
  return e;
}

function clear(id) {
  const g = $(id);
  while (g.firstChild) g.removeChild(g.firstChild);
  return g;
}

const fmt = (v, d = 2) => (Number.isFinite(v) ? v.toFixed(d) : '–');
const idKey = (id) => JSON.stringify(id);
const idText = (id) => (typeof id === 'string' ? id : JSON.stringify(id));

function pathD(points) {
  let d = '';
  for (let i = 0; i < points.length; i++) d += (i ? 'L' : 'M') + points[i][0] + ' ' + points[i][1];
  return d;
}

function escapeHtml(s) {
  return String(s).replace(/[&<>"']/g, (c) => ({ '&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;', "'": '&#39;' })[c]);
}

/** Linear interpolation of a track (sorted by t) at time t; null outside it. */
function at(track, t) {
  const p = track.points;
  if (!p.length || t < p[0].t - TIME_EPS || t > p[p.length - 1].t + TIME_EPS) return null;
  for (let i = 0; i < p.length; i++) {
    if (Math.abs(p[i].t - t) <= TIME_EPS) return [p[i].x, p[i].y];
    if (p[i].t > t) {
      const a = p[i - 1], b = p[i], w = (t - a.t) / (b.t - a.t);
      return [a.x + w * (b.x - a.x), a.y + w * (b.y - a.y)];
    }
  }
  return null;
}

// ---------------------------------------------------------------------------------------------- the scene

/** Tracks per agent and the frame times, when the JSON looks like a scene; null otherwise. */
function analyse(scene) {
  if (!scene || typeof scene !== 'object' || !Array.isArray(scene.frames) || !scene.frames.length) return null;
  const times = [];
  const tracks = new Map();
  for (const f of scene.frames) {
    if (!f || typeof f.t !== 'number' || !Array.isArray(f.agents)) return null;
    times.push(f.t);
    for (const a of f.agents) {
      // Positions the API refuses (beyond ±1e5 m) are left out, so that one typo does not shrink the scene to a dot.
      if (!a || typeof a.x !== 'number' || typeof a.y !== 'number' || !(Math.abs(a.x) <= COORD_LIMIT_M) || !(Math.abs(a.y) <= COORD_LIMIT_M)) continue;
      const key = idKey(a.id);
      let tr = tracks.get(key);
      if (!tr) {
        tr = { key, id: a.id, type: String(a.type), points: [], index: tracks.size };
        tracks.set(key, tr);
      }
      if (!tr.points.length || f.t > tr.points[tr.points.length - 1].t) tr.points.push({ t: f.t, x: a.x, y: a.y });
    }
  }
  return { times, tracks };
}

/** The frame t0 defaults to: the first that leaves 2.8 s of history, or later so that the future drawn is at most 4.8 s. */
function defaultT0(times) {
  const first = times.findIndex((t) => t - times[0] >= HISTORY_S - TIME_EPS);
  if (first < 0) return times.length - 1;
  const want = Math.max(times[0] + HISTORY_S, times[times.length - 1] - DT * PRED_LEN);
  let best = first;
  for (let i = first; i < times.length; i++) if (Math.abs(times[i] - want) < Math.abs(times[best] - want)) best = i;
  return best;
}

function t0() {
  return state.shape && state.t0Index >= 0 ? state.shape.times[state.t0Index] : NaN;
}

/** One agent per line: readable, and short lines let an error's position be scrolled to. */
function formatScene(obj) {
  if (!obj || typeof obj !== 'object' || !Array.isArray(obj.frames)) return JSON.stringify(obj, null, 1);
  const pairs = (o, skip) => Object.keys(o).filter((k) => k !== skip).map((k) => JSON.stringify(k) + ': ' + JSON.stringify(o[k]));
  const frames = obj.frames.map((f) => {
    if (!f || typeof f !== 'object' || !Array.isArray(f.agents)) return '  ' + JSON.stringify(f);
    const head = pairs(f, 'agents').map((p) => p + ', ').join('');
    const agents = f.agents.map((a) => '    ' + JSON.stringify(a)).join(',\n');
    return '  {' + head + '"agents": [\n' + agents + '\n  ]}';
  });
  return '{' + pairs(obj, 'frames').map((p) => p + ', ').join('') + '"frames": [\n' + frames.join(',\n') + '\n]}\n';
}

/** Where the value at `path` (`frames[3].agents[2].x`) sits in the JSON text: [start, end], or the deepest
 *  enclosing value found, or null. A tiny scanner, because JSON.parse forgets positions. */
function locate(text, path) {
  const want = [];
  path.replace(/\[(\d+)\]|([^.[\]]+)/g, (_, n, k) => want.push(n !== undefined ? Number(n) : k));
  let i = 0;
  let best = null;
  const ws = () => { while (i < text.length && ' \t\n\r'.includes(text[i])) i++; };
  const str = () => {
    const s = i++;
    while (i < text.length && text[i] !== '"') i += text[i] === '\\' ? 2 : 1;
    i++;
    return JSON.parse(text.slice(s, i));
  };
  const FOUND = {};
  const value = (depth, matching) => {
    ws();
    const start = i;
    const c = text[i];
    if (c === '{') {
      i++; ws();
      if (text[i] === '}') i++;
      else for (;;) {
        ws();
        const key = str();
        ws();
        if (text[i++] !== ':') throw new Error('expected :');
        value(depth + 1, matching && depth < want.length && want[depth] === key);
        ws();
        const sep = text[i++];
        if (sep === '}') break;
        if (sep !== ',') throw new Error('expected , or }');
      }
    } else if (c === '[') {
      i++; ws();
      let n = 0;
      if (text[i] === ']') i++;
      else for (;;) {
        value(depth + 1, matching && depth < want.length && want[depth] === n);
        n++;
        ws();
        const sep = text[i++];
        if (sep === ']') break;
        if (sep !== ',') throw new Error('expected , or ]');
      }
    } else if (c === '"') str();
    else {
      while (i < text.length && !' \t\n\r,]}'.includes(text[i])) i++;
      if (i === start) throw new Error('expected a value');
    }
    if (matching && (!best || depth > best.depth)) best = { start, end: i, depth };
    if (matching && depth === want.length) throw FOUND;
  };
  try {
    value(0, true);
  } catch (e) {
    if (e !== FOUND && !best) return null;
  }
  return best && best.depth > 0 ? [best.start, best.end] : null;
}

function sceneInfo() {
  const info = $('scene-info');
  if (!state.text.trim()) return (info.textContent = 'no scene');
  if (!state.scene) return (info.textContent = 'not JSON yet; Predict sends it as it is');
  const sh = state.shape;
  if (!sh) return (info.textContent = 'JSON, but not frames of agents; Predict sends it as it is');
  let peds = 0, vehs = 0;
  for (const tr of sh.tracks.values()) tr.type === 'pedestrian' ? peds++ : tr.type === 'vehicle' ? vehs++ : 0;
  const span = sh.times[sh.times.length - 1] - sh.times[0];
  const hz = sh.times.length > 1 ? (sh.times.length - 1) / span : 0;
  info.textContent = `${peds} pedestrians, ${vehs} vehicles, ${sh.times.length} frames over ${fmt(span, 1)} s (${fmt(hz, 1)} Hz)`;
}

function setupT0() {
  const input = $('t0');
  const sh = state.shape;
  if (!sh) {
    input.disabled = true;
    $('t0-out').textContent = '';
    state.t0Index = -1;
    return;
  }
  const first = sh.times.findIndex((t) => t - sh.times[0] >= HISTORY_S - TIME_EPS);
  input.min = String(first < 0 ? sh.times.length - 1 : first);
  input.max = String(sh.times.length - 1);
  input.disabled = input.min === input.max;
  state.t0Index = defaultT0(sh.times);
  input.value = String(state.t0Index);
  showT0();
}

function showT0() {
  const sh = state.shape;
  const t = t0();
  const future = sh.times[sh.times.length - 1] - t;
  $('t0-out').textContent = `${fmt(t, 2)} s (frame ${state.t0Index + 1}/${sh.times.length}` + (future > TIME_EPS ? `, ${fmt(future, 1)} s of future` : '') + ')';
}

/** A new scene text: parse what can be parsed, take the scene's own model, samples and seed into the controls. */
function setText(text, { format = false, adopt = true, predict = true } = {}) {
  let scene = null;
  try {
    scene = JSON.parse(text);
  } catch (_) {
    scene = null;
  }
  if (format && scene !== null) text = formatScene(scene);
  if ($('scene-text').value !== text) $('scene-text').value = text;
  state.text = text;
  state.scene = scene;
  state.shape = analyse(scene);
  state.results = [];
  if (adopt && scene && typeof scene === 'object') {
    if (Number.isInteger(scene.num_samples)) $('num-samples').value = scene.num_samples;
    if (Number.isInteger(scene.seed)) $('seed').value = scene.seed;
    if (typeof scene.model === 'string' && state.models.some((m) => m.name === scene.model)) {
      $('model-a').value = scene.model;
      showModel('a');
    }
  }
  clearError();
  sceneInfo();
  setupT0();
  state.userMoved = false;
  draw();
  fit();
  if (predict) schedule();
}

function loadExample(name) {
  if (!EXAMPLES[name]) return;
  setText(JSON.stringify(EXAMPLES[name]), { format: true });
  $('status').textContent = `example ${name}`;
}

function loadFile(file) {
  const reader = new FileReader();
  reader.onload = () => {
    $('example').value = '';
    setText(String(reader.result), { format: true });
    $('status').textContent = `file ${file.name}`;
  };
  reader.onerror = () => showLocalError(`cannot read ${file.name}: ${reader.error}`);
  reader.readAsText(file);
}

async function loadSynth() {
  const params = new URLSearchParams();
  for (const k of ['pedestrians', 'vehicles', 'seed', 'hz', 'history_s']) {
    const v = $('synth-' + k).value.trim();
    if (v !== '') params.set(k, v);
  }
  const url = 'v1/synth?' + params;
  clearError();
  try {
    const resp = await apiFetch(url);
    const text = await resp.text();
    if (!resp.ok) return showApiError(resp.status, text, 'synth');
    $('example').value = '';
    setText(text, { format: true });
    $('status').textContent = `synthetic scene from GET /${url}`;
  } catch (e) {
    showLocalError(`cannot reach the server: ${e.message}`);
  }
}

// ---------------------------------------------------------------------------------------------- models

async function loadModels() {
  const resp = await apiFetch('v1/models');
  if (!resp.ok) throw new Error(`GET /v1/models answered ${resp.status}`);
  const list = await resp.json();
  state.models = list.models;
  state.defaultModel = list.default;
  const a = $('model-a'), b = $('model-b');
  for (const m of list.models) {
    const label = m.name + (m.name === list.default ? ' (default)' : '');
    a.appendChild(new Option(label, m.name));
    b.appendChild(new Option(label, m.name));
  }
  a.value = list.default;
  showModel('a');
  showModel('b');
}

function showModel(slot) {
  const name = $('model-' + slot).value;
  const m = state.models.find((x) => x.name === name);
  $(`model-${slot}-desc`).textContent = m
    ? `${m.description} · ${m.stochastic ? 'stochastic' : 'deterministic'}, ${m.uses_social ? 'social' : 'no social'} interaction, ${m.uses_vehicles ? 'sees vehicles' : 'ignores vehicles'} · ${m.version}`
    : '';
  $('legend-' + slot).textContent = name;
  if (slot === 'b') $('legend-b-item').hidden = !name;
}

// ---------------------------------------------------------------------------------------------- prediction

/** What the page sends: the scene as loaded, cut at t0 (the API takes the last frame as t0), with the controls'
 *  model, samples and seed. Text that is not a scene goes as it is, so that the server's own message explains it. */
const SEED_MARK = '\u0000seed';
function requestBody(model, seed) {
  if (!state.scene || typeof state.scene !== 'object' || Array.isArray(state.scene)) return state.text;
  const body = Object.assign({}, state.scene);
  if (state.shape) body.frames = state.scene.frames.slice(0, state.t0Index + 1);
  body.model = model;
  const n = $('num-samples').value.trim();
  if (n !== '') body.num_samples = Number(n);
  else delete body.num_samples;
  // The modes and Gaussians to draw, beside whatever output the scene asks for itself.
  if ($('show-modes').checked) {
    const samples = Number.isInteger(body.num_samples) ? body.num_samples : 20;
    body.output = Object.assign({ modes: Math.max(1, Math.min(MODES, samples)), gaussian: true }, body.output || {});
  }
  // The plans drawn or pasted, beside the scene's own, and the conflicts to list.
  if (state.plans.length) body.plans = (Array.isArray(body.plans) ? body.plans : []).concat(state.plans);
  if ($('show-conflicts').checked) body.output = Object.assign({ conflicts: {} }, body.output || {});
  if (state.alternatives) body.alternatives = state.alternatives;
  delete body.seed;
  if (seed === '') return JSON.stringify(body);
  // Seeds are u64 and JavaScript numbers stop being exact at 2^53: digits go into the JSON as they were typed.
  if (/^\d+$/.test(seed)) return JSON.stringify(Object.assign(body, { seed: SEED_MARK })).replace(JSON.stringify(SEED_MARK), seed);
  body.seed = Number(seed);
  return JSON.stringify(body);
}

let timer = null;
let typing = null;
/** Predicts soon when "on every change" is ticked: dragging t0 or changing a model re-predicts. */
function schedule() {
  if (!$('auto').checked || !state.models.length || !state.text.trim()) return;
  clearTimeout(timer);
  timer = setTimeout(predict, 120);
}

function busy(delta) {
  state.pending += delta;
  document.body.dataset.state = state.pending > 0 ? 'busy' : state.failed ? 'error' : 'ready';
}

async function predict() {
  clearTimeout(timer);
  // Text typed a moment ago may not have been parsed yet.
  clearTimeout(typing);
  if ($('scene-text').value !== state.text) setText($('scene-text').value, { predict: false });
  const gen = ++state.generation;
  busy(1);
  try {
    const models = [['a', $('model-a').value]];
    if ($('model-b').value) models.push(['b', $('model-b').value]);
    const results = [];
    let seed = $('seed').value.trim();
    let failure = null;
    for (const [slot, model] of models) {
      const started = performance.now();
      let resp, text;
      try {
        resp = await apiFetch('v1/predict', { method: 'POST', headers: { 'content-type': 'application/json' }, body: requestBody(model, seed) });
        text = await resp.text();
      } catch (e) {
        failure = () => showLocalError(`cannot reach the server: ${e.message}`);
        break;
      }
      if (!resp.ok) {
        const status = resp.status;
        failure = () => showApiError(status, text, 'predict', slot === 'b' ? `compared model ${model}` : '');
        break;
      }
      const forecast = JSON.parse(text);
      // A seed the server drew is reused for the comparison, so that both models see the same noise.
      if (seed === '') seed = String(forecast.seed);
      results.push({ slot, forecast, full: forecast, ms: performance.now() - started });
    }
    if (gen !== state.generation) return; // a newer prediction is under way
    state.predictions++;
    document.body.dataset.predictions = String(state.predictions);
    state.results = failure ? [] : results;
    state.failed = !!failure;
    clearError();
    if (failure) failure();
    listAlternatives();
    const drawing = performance.now();
    draw();
    if (!state.userMoved) fit();
    if (!failure) {
      const f = results[0].forecast;
      const ms = results.map((r) => `${r.forecast.model} ${fmt(r.ms, 0)} ms`).join(', ');
      $('status').textContent = `${f.pedestrians.length} pedestrians × ${f.num_samples} samples, seed ${seed}, t0 ${f.t0} (${ms}; drawn in ${fmt(performance.now() - drawing, 0)} ms)`;
    }
  } finally {
    busy(-1);
  }
}

// ---------------------------------------------------------------------------------------------- errors

function clearError() {
  state.failed = false;
  busy(0);
  const box = $('error');
  box.hidden = true;
  box.innerHTML = '';
  delete box.dataset.code;
  for (const e of document.querySelectorAll('.offending')) e.classList.remove('offending');
  clear('layer-marks');
}

function showLocalError(message) {
  state.failed = true;
  const box = $('error');
  box.innerHTML = `<p class="message">${escapeHtml(message)}</p>`;
  box.hidden = false;
  busy(0);
}

/** The API's error, with its code, message and paths, placed beside the input that caused it. */
function showApiError(status, text, context, prefix = '') {
  state.failed = true;
  let err;
  try {
    err = JSON.parse(text).error;
  } catch (_) {
    err = null;
  }
  if (!err || typeof err.code !== 'string') err = { code: `http_${status}`, message: text.slice(0, 300), details: [] };
  const box = $('error');
  box.dataset.code = err.code;
  const details = (err.details || [])
    .map((d) => `<li><code class="path">${escapeHtml(d.path || '(the request)')}</code>: <span class="reason">${escapeHtml(d.reason)}</span></li>`)
    .join('');
  box.innerHTML =
    `<div>${prefix ? escapeHtml(prefix) + ': ' : ''}<span class="code">${escapeHtml(err.code)}</span> (HTTP ${status})</div>` +
    `<p class="message">${escapeHtml(err.message)}</p>` +
    (details ? `<ul>${details}</ul>` : '');
  box.hidden = false;

  const path = (err.details && err.details[0] && err.details[0].path) || '';
  const root = path.split(/[.[]/)[0];
  let anchor = $('scene-text');
  // The count limits carry no path (a scene has no single place where it has too many pedestrians).
  const synthInput = { too_many_pedestrians: 'pedestrians', too_many_vehicles: 'vehicles', too_many_agents: 'pedestrians', too_many_frames: 'history_s' }[err.code];
  if (context === 'synth') anchor = $('synth-' + (root || synthInput)) || $('synth-form');
  else if (root === 'num_samples') anchor = $('num-samples');
  else if (root === 'seed') anchor = $('seed');
  else if (root === 'model') anchor = $(prefix ? 'model-b' : 'model-a');
  anchor.classList.add('offending');
  // The box goes right under the offending control, or under the text for the scene itself.
  const after = anchor === $('scene-text') ? $('scene-text').nextElementSibling : anchor.closest('.row, fieldset') || anchor;
  after.insertAdjacentElement('afterend', box);
  if (anchor === $('scene-text')) selectInText(path, err);
  busy(0);
}

function selectInText(path, err) {
  const ta = $('scene-text');
  let span = path ? locate(ta.value, path) : null;
  if (!span) {
    // serde's syntax errors say "at line L column C"
    const m = /line (\d+) column (\d+)/.exec(err.message);
    if (m) {
      const lines = ta.value.split('\n');
      let off = 0;
      for (let l = 0; l < Number(m[1]) - 1 && l < lines.length; l++) off += lines[l].length + 1;
      off += Math.max(0, Number(m[2]) - 1);
      span = [Math.max(0, off - 1), Math.min(ta.value.length, off + 1)];
    }
  }
  if (!span) return;
  ta.focus({ preventScroll: true });
  ta.setSelectionRange(span[0], span[1]);
  const line = ta.value.slice(0, span[0]).split('\n').length - 1;
  const lh = parseFloat(getComputedStyle(ta).lineHeight) || 14;
  ta.scrollTop = Math.max(0, (line - 3) * lh);
  ta.dataset.selected = ta.value.slice(span[0], span[1]);
  markAgentAt(path);
}

/** A ring on the map around the agent an error names, when it can be drawn. */
function markAgentAt(path) {
  const m = /^frames\[(\d+)\]\.agents\[(\d+)\]/.exec(path);
  if (!m || !state.scene || !Array.isArray(state.scene.frames)) return;
  const f = state.scene.frames[Number(m[1])];
  const a = f && Array.isArray(f.agents) && f.agents[Number(m[2])];
  if (!a || !state.shape) return;
  const tr = state.shape.tracks.get(idKey(a.id));
  const p = tr && tr.points[tr.points.length - 1];
  if (p) el('circle', { class: 'error-mark', cx: p.x, cy: p.y, r: 1.2 }, $('layer-marks'));
}

// ---------------------------------------------------------------------------------------------- drawing

function draw() {
  for (const id of ['layer-vehicles', 'layer-observed', 'layer-truth', 'layer-samples', 'layer-means', 'layer-modes', 'layer-agents']) clear(id);
  clearSkipped();
  const sh = state.shape;
  if (!sh) return drawResults();
  const now = t0();
  const horizonT = now + DT * PRED_LEN + TIME_EPS;
  const predicted = new Map();
  for (const r of state.results) for (const p of r.forecast.pedestrians) predicted.set(idKey(p.id), true);

  for (const tr of sh.tracks.values()) {
    const past = tr.points.filter((p) => p.t <= now + TIME_EPS);
    const future = tr.points.filter((p) => p.t > now + TIME_EPS && p.t <= horizonT);
    const last = past[past.length - 1];
    if (tr.type === 'vehicle') {
      if (past.length > 1) el('path', { class: 'veh-track', d: pathD(past.map((p) => [p.x, p.y])) }, $('layer-vehicles'));
      if (last && future.length) el('path', { class: 'veh-future', d: pathD([last, ...future].map((p) => [p.x, p.y])) }, $('layer-vehicles'));
      if (last && Math.abs(last.t - now) <= TIME_EPS) vehicleBox(tr, past, 'veh-box');
      continue;
    }
    if (past.length > 1) el('path', { class: 'observed', 'data-ped': tr.index, d: pathD(past.map((p) => [p.x, p.y])) }, $('layer-observed'));
    if (tr.type === 'pedestrian' && last && future.length) {
      el('path', { class: 'truth', 'data-ped': tr.index }, $('layer-truth')).__points = [last, ...future];
    }
    if (last && Math.abs(last.t - now) <= TIME_EPS) {
      const c = el('circle', { class: 'ped' + (predicted.has(tr.key) || !state.results.length ? '' : ' unpredicted'), cx: last.x, cy: last.y, r: 0.3, 'data-ped': tr.index }, $('layer-agents'));
      c.__track = tr;
    }
  }

  for (const r of state.results) {
    const cls = 'm-' + r.slot;
    for (const p of r.forecast.pedestrians) {
      const tr = sh.tracks.get(idKey(p.id));
      const start = tr && at(tr, now);
      const prefix = start ? [start] : [];
      for (const s of p.samples) {
        const e = el('path', { class: `sample ${cls}`, 'data-ped': tr ? tr.index : -1, 'data-model': r.forecast.model }, $('layer-samples'));
        e.__points = prefix.concat(s);
      }
      const m = el('path', { class: `mean ${cls}`, 'data-ped': tr ? tr.index : -1, 'data-model': r.forecast.model }, $('layer-means'));
      m.__points = prefix.concat(p.mean);
      // Wider and darker the likelier; labelled with its probability at its end.
      for (const mode of p.modes || []) {
        const attrs = { class: `mode ${cls}`, 'data-ped': tr ? tr.index : -1, 'data-probability': mode.probability };
        const e = el('path', Object.assign(attrs, { 'stroke-width': 1.5 + 5 * mode.probability, 'stroke-opacity': 0.35 + 0.65 * mode.probability }), $('layer-modes'));
        e.__points = prefix.concat(mode.trajectory);
        // Placed at the end of what the horizon shows (drawHorizon).
        const label = el('text', { class: `mode-label ${cls}`, 'data-ped': tr ? tr.index : -1 }, $('layer-modes'));
        label.textContent = `${Math.round(mode.probability * 100)}%`;
        label.__trajectory = mode.trajectory;
      }
    }
    for (const s of r.forecast.skipped) addSkipped(s, r.slot);
  }
  drawPlans();
  drawConflicts();
  drawHorizon();
  drawResults();
}

// ---------------------------------------------------------------------------------------------- plans and conflicts

/** `points` (two or more clicks) as a plan's 12 positions: at k/12 of the way along them, k = 1…12. */
function resample(points) {
  const lengths = [0];
  for (let i = 1; i < points.length; i++) lengths.push(lengths[i - 1] + Math.hypot(points[i][0] - points[i - 1][0], points[i][1] - points[i - 1][1]));
  const total = lengths[lengths.length - 1];
  const path = [];
  for (let k = 1; k <= PRED_LEN; k++) {
    const d = (total * k) / PRED_LEN;
    let i = 1;
    while (i < points.length - 1 && lengths[i] < d) i++;
    const seg = lengths[i] - lengths[i - 1];
    const w = seg > 0 ? (d - lengths[i - 1]) / seg : 1;
    const round = (v) => Math.round(v * 1000) / 1000;
    path.push([round(points[i - 1][0] + w * (points[i][0] - points[i - 1][0])), round(points[i - 1][1] + w * (points[i][1] - points[i - 1][1]))]);
  }
  return path;
}

/** #plans-text as the plans to send: a JSON array of {id, path, footprint?}, or a note of what is wrong. */
function readPlans() {
  const text = $('plans-text').value.trim();
  const info = $('plans-info');
  info.classList.remove('bad');
  if (!text) {
    state.plans = [];
    info.textContent = '';
    return;
  }
  try {
    const plans = JSON.parse(text);
    if (!Array.isArray(plans)) throw new Error('plans are a JSON array');
    state.plans = plans;
    info.textContent = `${plans.length} plan${plans.length === 1 ? '' : 's'}`;
  } catch (e) {
    state.plans = [];
    info.textContent = `not sent: ${e.message}`;
    info.classList.add('bad');
  }
}

/** #alternatives-text as the alternatives to send: {vehicle, paths}, or a note of what is wrong. */
function readAlternatives() {
  const text = $('alternatives-text').value.trim();
  const info = $('alternatives-info');
  info.classList.remove('bad');
  state.alternatives = null;
  info.textContent = '';
  if (!text) return;
  try {
    const a = JSON.parse(text);
    if (!a || typeof a !== 'object' || Array.isArray(a) || !Array.isArray(a.paths)) throw new Error('alternatives are {"vehicle": id, "paths": [path, …]}');
    state.alternatives = a;
  } catch (e) {
    info.textContent = `not sent: ${e.message}`;
    info.classList.add('bad');
  }
}

/** The selector's options from the first model's answer (the request's own plans, then one per path), and each
 *  result's forecast as the alternative shown. A plan-blind model answers the same forecast for every path. */
function listAlternatives() {
  const select = $('alternative');
  const first = state.results[0] && state.results[0].full;
  const count = first && first.alternatives ? first.alternatives.length : 0;
  if (state.shown >= count) state.shown = -1;
  select.innerHTML = '<option value="-1">as planned</option>';
  for (let k = 0; k < count; k++) {
    const option = document.createElement('option');
    option.value = String(k);
    option.textContent = `path ${k + 1} of ${state.alternatives ? state.alternatives.vehicle : ''}`;
    select.appendChild(option);
  }
  select.value = String(state.shown);
  const info = $('alternatives-info');
  if (count && !info.classList.contains('bad')) {
    info.textContent = first.uses_plans ? `${count} alternatives` : `${count} alternatives; ${first.model} reads no plans: the same forecast, other conflicts`;
  }
  for (const r of state.results) {
    const alt = state.shown >= 0 && r.full.alternatives && r.full.alternatives[state.shown];
    r.forecast = alt ? Object.assign({}, r.full, { pedestrians: alt.pedestrians }) : r.full;
  }
}

function setPlans(plans) {
  $('plans-text').value = plans.length ? '[\n' + plans.map((p) => '  ' + JSON.stringify(p)).join(',\n') + '\n]' : '';
  readPlans();
  draw();
  schedule();
}

function toggleDrawing() {
  const svg = $('view');
  if (!state.drawing) {
    state.drawing = { points: [] };
    svg.classList.add('drawing');
    $('draw-plan').textContent = 'Done';
    return;
  }
  const { points } = state.drawing;
  state.drawing = null;
  svg.classList.remove('drawing');
  $('draw-plan').textContent = 'Draw';
  clear('layer-plans');
  if (points.length < 2) return draw();
  const id = $('plan-id').value.trim() || 'ego';
  setPlans(state.plans.filter((p) => p.id !== id).concat([{ id, path: resample(points) }]));
}

function drawPlans() {
  clear('layer-plans');
  for (const plan of state.plans) {
    if (!plan || !Array.isArray(plan.path) || plan.path.length < 2) continue;
    el('path', { class: 'plan', 'data-plan': plan.id, d: pathD(plan.path) }, $('layer-plans'));
  }
  const paths = state.alternatives && Array.isArray(state.alternatives.paths) ? state.alternatives.paths : [];
  paths.forEach((path, k) => {
    if (!Array.isArray(path) || path.length < 2) return;
    el('path', { class: 'alternative' + (k === state.shown ? ' chosen' : ''), 'data-alternative': k, d: pathD(path) }, $('layer-plans'));
  });
  if (state.drawing && state.drawing.points.length) {
    const pts = state.drawing.points;
    if (pts.length > 1) el('path', { class: 'plan-draft', d: pathD(pts) }, $('layer-plans'));
    for (const [x, y] of pts) el('circle', { class: 'plan-point', cx: x, cy: y, r: 0.25 }, $('layer-plans'));
  }
  const ids = $('vehicle-ids');
  ids.innerHTML = '';
  if (state.shape) for (const tr of state.shape.tracks.values()) if (tr.type === 'vehicle') el('option', { value: idText(tr.id) }, ids);
}

/** Each pedestrian whose samples come into a vehicle's footprint: a ring at t0, thicker the likelier, and a row
 *  of the table, likeliest first (the first model's answer). */
function drawConflicts() {
  clear('layer-conflicts');
  const table = $('conflicts');
  table.innerHTML = '';
  const r = state.results[0];
  if (!r || !$('show-conflicts').checked) return;
  const sh = state.shape;
  const rows = [];
  // Listed where a sample comes into the footprint: a calibrated probability is above 0 even where none does.
  for (const p of r.forecast.pedestrians) for (const c of p.conflicts || []) if ((c.sample_share ?? c.probability) > 0) rows.push({ p, c });
  rows.sort((x, y) => y.c.probability - x.c.probability || (x.c.first_step || 13) - (y.c.first_step || 13));
  let html = '<tr><th>pedestrian</th><th>vehicle</th><th>probability</th><th>from</th><th>closest</th></tr>';
  const worst = new Map();
  for (const { p, c } of rows) {
    const tr = sh && sh.tracks.get(idKey(p.id));
    const index = tr ? tr.index : -1;
    const from = c.first_step ? `+${fmt(c.first_step * DT, 1)} s` : '–';
    const source = c.source === 'plan' ? 'plan' : 'const. velocity';
    html += `<tr data-ped="${index}" data-vehicle="${escapeHtml(c.vehicle)}" data-probability="${c.probability}" class="${c.probability >= 0.5 ? 'hot' : ''}"><td>${escapeHtml(idText(p.id))}</td><td>${escapeHtml(c.vehicle)} <small>${source}</small></td><td>${Math.round(c.probability * 100)}%</td><td>${from}</td><td>${fmt(c.min_distance)} m</td></tr>`;
    if (tr && !(worst.get(index) >= c.probability)) worst.set(index, c.probability);
  }
  if (!rows.length) html += '<tr><td colspan="5" class="note">no sample comes into a vehicle\'s footprint</td></tr>';
  table.innerHTML = html;
  const now = t0();
  for (const [index, probability] of worst) {
    const tr = [...sh.tracks.values()].find((t) => t.index === index);
    const p = tr && at(tr, now);
    if (!p) continue;
    el('circle', { class: 'conflict-ring', 'data-ped': index, 'data-probability': probability, cx: p[0], cy: p[1], r: 0.9, 'stroke-width': 1 + 4 * probability }, $('layer-conflicts'));
  }
}

function vehicleBox(tr, past, cls) {
  const last = past[past.length - 1];
  let heading = 0;
  // The heading of the last move long enough to have one; a standing vehicle keeps its earlier direction.
  for (let i = past.length - 2; i >= 0; i--) {
    const dx = last.x - past[i].x, dy = last.y - past[i].y;
    if (Math.hypot(dx, dy) > 0.05) {
      heading = Math.atan2(dy, dx);
      break;
    }
  }
  const g = el('g', { class: cls, transform: `translate(${last.x} ${last.y}) rotate(${(heading * 180) / Math.PI})` }, $('layer-vehicles'));
  el('rect', { x: -VEHICLE_LEN / 2, y: -VEHICLE_WID / 2, width: VEHICLE_LEN, height: VEHICLE_WID, rx: 0.3 }, g);
  el('path', { d: `M${VEHICLE_LEN / 2 - 0.9} ${-VEHICLE_WID / 2}L${VEHICLE_LEN / 2} 0L${VEHICLE_LEN / 2 - 0.9} ${VEHICLE_WID / 2}`, fill: 'none' }, g);
  g.__track = tr;
  g.__heading = heading;
  return g;
}

/** Shows the first `state.horizon` steps of every forecast, the true future up to the same time, and where the
 *  vehicles of a recording really were then. */
function drawHorizon() {
  const k = state.horizon;
  $('horizon-out').textContent = `+${fmt(k * DT, 1)} s`;
  for (const e of document.querySelectorAll('#layer-samples path, #layer-means path, #layer-modes path')) {
    const pts = e.__points;
    const n = pts.length > PRED_LEN ? k + 1 : k; // with the t0 point in front
    e.setAttribute('d', n > 1 ? pathD(pts.slice(0, n)) : '');
  }
  drawEllipses(k);
  for (const label of document.querySelectorAll('#layer-modes text')) {
    if (k < 1) {
      label.setAttribute('display', 'none');
      continue;
    }
    const [x, y] = label.__trajectory[k - 1];
    label.removeAttribute('display');
    // Text in a y-up world: flipped back, 0.5 m high.
    label.setAttribute('transform', `translate(${x} ${y}) scale(0.04 -0.04)`);
  }
  const now = t0();
  for (const e of document.querySelectorAll('#layer-truth path')) {
    const pts = e.__points.filter((p) => p.t <= now + k * DT + TIME_EPS);
    e.setAttribute('d', pts.length > 1 ? pathD(pts.map((p) => [p.x, p.y])) : '');
  }
  for (const e of document.querySelectorAll('#layer-vehicles .veh-ghost')) e.remove();
  if (k > 0 && k < PRED_LEN && state.shape) {
    for (const box of document.querySelectorAll('#layer-vehicles .veh-box')) {
      const p = at(box.__track, now + k * DT);
      if (!p) continue;
      const g = box.cloneNode(true);
      g.setAttribute('class', 'veh-ghost');
      g.setAttribute('transform', `translate(${p[0]} ${p[1]}) rotate(${(box.__heading * 180) / Math.PI})`);
      $('layer-vehicles').appendChild(g);
    }
  }
}

/** The 90% ellipse of every pedestrian's Gaussian at step k (none at t0). */
function drawEllipses(k) {
  clear('layer-ellipses');
  if (k < 1) return;
  for (const r of state.results) {
    for (const p of r.forecast.pedestrians) {
      const g = p.gaussian && p.gaussian[k - 1];
      if (!g) continue;
      const tr = state.shape && state.shape.tracks.get(idKey(p.id));
      const e = g.ellipse_90;
      el('ellipse', {
        class: `ellipse m-${r.slot}`,
        'data-ped': tr ? tr.index : -1,
        cx: g.mean[0],
        cy: g.mean[1],
        rx: e.semi_major,
        ry: e.semi_minor,
        transform: `rotate(${(e.angle * 180) / Math.PI} ${g.mean[0]} ${g.mean[1]})`,
      }, $('layer-ellipses'));
    }
  }
}

function clearSkipped() {
  $('skipped').innerHTML = '';
  $('skipped-box').hidden = true;
}

function addSkipped(s, slot) {
  const key = idKey(s.id);
  const list = $('skipped');
  // Both models skip the same agents; list each once.
  if (list.querySelector(`li[data-key="${CSS.escape(key)}"]`)) return;
  const li = document.createElement('li');
  li.dataset.key = key;
  li.dataset.reason = s.reason;
  li.innerHTML = `<code>${escapeHtml(idText(s.id))}</code> (${escapeHtml(s.type)}): ${escapeHtml(s.reason.replace(/_/g, ' '))}`;
  list.appendChild(li);
  $('skipped-box').hidden = false;
  const tr = state.shape && state.shape.tracks.get(key);
  const past = tr ? tr.points.filter((p) => p.t <= t0() + TIME_EPS) : [];
  const p = past[past.length - 1];
  if (p && slot === 'a') {
    const g = el('g', { class: 'skipped-mark', 'data-skipped': key }, $('layer-agents'));
    const d = 0.35;
    el('line', { x1: p.x - d, y1: p.y - d, x2: p.x + d, y2: p.y + d }, g);
    el('line', { x1: p.x - d, y1: p.y + d, x2: p.x + d, y2: p.y - d }, g);
    const t = el('title', {}, g);
    t.textContent = `${idText(s.id)}: ${s.reason}`;
  }
}

/** Best-of-S displacement against the recording's own future, where the recording reaches t0 + 4.8 s. */
function accuracy(forecast) {
  const sh = state.shape;
  const now = t0();
  let ade = 0, fde = 0, n = 0;
  for (const p of forecast.pedestrians) {
    const tr = sh.tracks.get(idKey(p.id));
    if (!tr) continue;
    const truth = [];
    for (let k = 1; k <= PRED_LEN; k++) truth.push(at(tr, now + k * DT));
    if (truth.some((x) => !x)) continue;
    let bestA = Infinity, bestF = Infinity;
    for (const s of p.samples) {
      let sum = 0;
      for (let k = 0; k < PRED_LEN; k++) sum += Math.hypot(s[k][0] - truth[k][0], s[k][1] - truth[k][1]);
      bestA = Math.min(bestA, sum / PRED_LEN);
      bestF = Math.min(bestF, Math.hypot(s[PRED_LEN - 1][0] - truth[PRED_LEN - 1][0], s[PRED_LEN - 1][1] - truth[PRED_LEN - 1][1]));
    }
    ade += bestA;
    fde += bestF;
    n++;
  }
  return n ? { ade: ade / n, fde: fde / n, n } : null;
}

function drawResults() {
  const table = $('results');
  table.innerHTML = '';
  if (!state.results.length) return;
  const rows = state.results.map((r) => ({ r, acc: accuracy(r.forecast) }));
  const withTruth = rows.some((x) => x.acc);
  let html = '<tr><th>model</th><th>version</th><th>peds</th><th>skipped</th><th>ms</th>' + (withTruth ? '<th>minADE</th><th>minFDE</th>' : '') + '</tr>';
  for (const { r, acc } of rows) {
    const f = r.forecast;
    html += `<tr data-model="${escapeHtml(f.model)}"><td><span class="swatch ${r.slot}"></span>${escapeHtml(f.model)}</td><td>${escapeHtml(f.model_version.slice(0, 7))}</td><td>${f.pedestrians.length}</td><td>${f.skipped.length}</td><td>${fmt(r.ms, 0)}</td>`;
    if (withTruth) html += acc ? `<td class="ade">${fmt(acc.ade)}</td><td class="fde">${fmt(acc.fde)}</td>` : '<td>–</td><td>–</td>';
    html += '</tr>';
  }
  table.innerHTML = html;
  const acc = rows.find((x) => x.acc);
  if (acc) table.insertAdjacentHTML('beforeend', `<tr><td colspan="7" class="note">best of ${rows[0].r.forecast.num_samples} against the recorded future of ${acc.acc.n} pedestrians, metres</td></tr>`);
}

// ---------------------------------------------------------------------------------------------- view: pan, zoom, scale

function bounds() {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  const add = (x, y) => {
    if (!Number.isFinite(x) || !Number.isFinite(y)) return;
    x0 = Math.min(x0, x); x1 = Math.max(x1, x);
    y0 = Math.min(y0, y); y1 = Math.max(y1, y);
  };
  // Pedestrians and where vehicles are at t0: a vehicle's whole track would shrink the people to dots.
  if (state.shape) {
    const now = t0();
    for (const tr of state.shape.tracks.values()) {
      if (tr.type === 'vehicle') {
        const p = at(tr, now);
        if (p) add(p[0], p[1]);
      } else for (const p of tr.points) if (p.t <= now + DT * PRED_LEN + TIME_EPS) add(p.x, p.y);
    }
  }
  for (const r of state.results) for (const p of r.forecast.pedestrians) for (const q of p.mean) add(q[0], q[1]);
  if (x0 > x1) return [-10, -10, 10, 10];
  return [x0, y0, x1, y1];
}

function fit() {
  const svg = $('view');
  const W = svg.clientWidth || 800, H = (svg.clientHeight || 600) - 40;
  const [x0, y0, x1, y1] = bounds();
  const w = Math.max(x1 - x0, 2), h = Math.max(y1 - y0, 2);
  const s = 0.92 * Math.min(W / w, H / h);
  state.view = { s, tx: W / 2 - s * (x0 + x1) / 2, ty: H / 2 + s * (y0 + y1) / 2 };
  applyView();
}

/** One scale for x and y (equal axes), y up as in the caller's metric frame. */
function applyView() {
  const { s, tx, ty } = state.view;
  $('world').setAttribute('transform', `matrix(${s} 0 0 ${-s} ${tx} ${ty})`);
  drawGridAndScale();
}

function toWorld(px, py) {
  const { s, tx, ty } = state.view;
  return [(px - tx) / s, (ty - py) / s];
}

function niceStep(metres) {
  const p = Math.pow(10, Math.floor(Math.log10(metres)));
  for (const m of [1, 2, 5, 10]) if (m * p >= metres) return m * p;
  return 10 * p;
}

function drawGridAndScale() {
  const svg = $('view');
  const W = svg.clientWidth || 800, H = svg.clientHeight || 600;
  const { s } = state.view;
  const step = niceStep(90 / s);
  const [wx0, wy1] = toWorld(0, 0);
  const [wx1, wy0] = toWorld(W, H);
  const grid = clear('layer-grid');
  grid.setAttribute('class', 'grid');
  if ((wx1 - wx0) / step < 400 && (wy1 - wy0) / step < 400) {
    for (let x = Math.ceil(wx0 / step) * step; x <= wx1; x += step) el('line', { x1: x, y1: wy0, x2: x, y2: wy1, class: Math.abs(x) < step / 2 ? 'axis' : '' }, grid);
    for (let y = Math.ceil(wy0 / step) * step; y <= wy1; y += step) el('line', { x1: wx0, y1: y, x2: wx1, y2: y, class: Math.abs(y) < step / 2 ? 'axis' : '' }, grid);
  }
  const bar = clear('scalebar');
  const len = step * s;
  const x = 16, y = H - 58;
  el('rect', { x: x - 6, y: y - 20, width: len + 60, height: 30, rx: 3 }, bar);
  el('line', { x1: x, y1: y, x2: x + len, y2: y }, bar);
  el('line', { x1: x, y1: y - 5, x2: x, y2: y + 5 }, bar);
  el('line', { x1: x + len, y1: y - 5, x2: x + len, y2: y + 5 }, bar);
  const t = el('text', { x: x + len + 6, y: y + 4, id: 'scale-label' }, bar);
  t.textContent = step >= 1 ? `${step} m` : `${Math.round(step * 100)} cm`;
  bar.dataset.metres = String(step);
  bar.dataset.pixels = String(len);
}

function setupView() {
  const svg = $('view');
  let drag = null;
  svg.addEventListener('pointerdown', (e) => {
    if (e.button !== 0) return;
    if (state.drawing) {
      const r = svg.getBoundingClientRect();
      state.drawing.points.push(toWorld(e.clientX - r.left, e.clientY - r.top).map((v) => Math.round(v * 1000) / 1000));
      $('draw-plan').textContent = `Done (${state.drawing.points.length})`;
      drawPlans();
      return;
    }
    drag = { x: e.clientX, y: e.clientY, tx: state.view.tx, ty: state.view.ty };
    svg.setPointerCapture(e.pointerId);
    svg.classList.add('panning');
  });
  svg.addEventListener('pointermove', (e) => {
    const r = svg.getBoundingClientRect();
    const [wx, wy] = toWorld(e.clientX - r.left, e.clientY - r.top);
    $('cursor').textContent = `x ${fmt(wx)} m, y ${fmt(wy)} m`;
    if (!drag) return;
    state.view.tx = drag.tx + e.clientX - drag.x;
    state.view.ty = drag.ty + e.clientY - drag.y;
    state.userMoved = true;
    applyView();
  });
  const end = () => {
    drag = null;
    svg.classList.remove('panning');
  };
  svg.addEventListener('pointerup', end);
  svg.addEventListener('pointercancel', end);
  svg.addEventListener('wheel', (e) => {
    e.preventDefault();
    const r = svg.getBoundingClientRect();
    const px = e.clientX - r.left, py = e.clientY - r.top;
    const f = Math.exp(-e.deltaY * 0.0015);
    const v = state.view;
    // zoom about the cursor: the world point under it stays put
    v.tx = px - (px - v.tx) * f;
    v.ty = py - (py - v.ty) * f;
    v.s *= f;
    state.userMoved = true;
    applyView();
  }, { passive: false });
  svg.addEventListener('dblclick', () => {
    state.userMoved = false;
    fit();
  });
  // Hovering a pedestrian (its dot, track or any of its samples) highlights all of its forecast.
  svg.addEventListener('mouseover', (e) => {
    const t = e.target.closest('[data-ped]');
    if (!t || t.dataset.ped === '-1') return;
    highlight(t.dataset.ped, e);
  });
  svg.addEventListener('mouseout', (e) => {
    const t = e.target.closest('[data-ped]');
    if (t && !(e.relatedTarget && e.relatedTarget.closest && e.relatedTarget.closest(`[data-ped="${t.dataset.ped}"]`))) unhighlight();
  });
  window.addEventListener('resize', () => (state.userMoved ? applyView() : fit()));
}

function highlight(index, e) {
  unhighlight();
  $('view').classList.add('focus');
  for (const x of document.querySelectorAll(`#world [data-ped="${index}"]`)) x.classList.add('hl');
  const tr = state.shape && [...state.shape.tracks.values()].find((t) => String(t.index) === String(index));
  if (!tr) return;
  const lines = [`<b>${escapeHtml(idText(tr.id))}</b> (${escapeHtml(tr.type)})`];
  for (const r of state.results) {
    const p = r.forecast.pedestrians.find((q) => idKey(q.id) === tr.key);
    if (!p) continue;
    const end = p.mean[PRED_LEN - 1];
    lines.push(`${escapeHtml(r.forecast.model)}: observed ${p.observed_steps}/8 steps, mean at +4.8 s (${fmt(end[0])}, ${fmt(end[1])})`);
  }
  const tip = $('tooltip');
  tip.innerHTML = lines.join('<br>');
  tip.hidden = false;
  const r = $('stage').getBoundingClientRect();
  tip.style.left = `${Math.min(e.clientX - r.left + 14, r.width - 290)}px`;
  tip.style.top = `${e.clientY - r.top + 14}px`;
}

function unhighlight() {
  $('view').classList.remove('focus');
  for (const x of document.querySelectorAll('#world .hl')) x.classList.remove('hl');
  $('tooltip').hidden = true;
}

// ---------------------------------------------------------------------------------------------- wiring

let player = null;
function togglePlay() {
  if (player) {
    clearInterval(player);
    player = null;
    $('play').textContent = '▶';
    return;
  }
  $('play').textContent = '⏸';
  state.horizon = 0;
  // Real time: one step of 0.4 s every 0.4 s.
  player = setInterval(() => {
    state.horizon = state.horizon >= PRED_LEN ? 0 : state.horizon + 1;
    $('horizon').value = String(state.horizon);
    drawHorizon();
    if (state.horizon === PRED_LEN) togglePlay();
  }, DT * 1000);
}

function setupDrop() {
  const hint = $('drop-hint');
  let depth = 0;
  document.addEventListener('dragenter', (e) => {
    e.preventDefault();
    depth++;
    hint.hidden = false;
  });
  document.addEventListener('dragleave', () => {
    if (--depth <= 0) {
      depth = 0;
      hint.hidden = true;
    }
  });
  document.addEventListener('dragover', (e) => e.preventDefault());
  document.addEventListener('drop', (e) => {
    e.preventDefault();
    depth = 0;
    hint.hidden = true;
    const file = e.dataTransfer.files && e.dataTransfer.files[0];
    if (file) loadFile(file);
    else {
      const text = e.dataTransfer.getData('text/plain');
      if (text) setText(text, { format: true });
    }
  });
}

function setup() {
  $('example').addEventListener('change', (e) => loadExample(e.target.value));
  $('synth').addEventListener('click', loadSynth);
  $('file').addEventListener('change', (e) => e.target.files[0] && loadFile(e.target.files[0]));
  $('scene-text').addEventListener('input', () => {
    clearTimeout(typing);
    typing = setTimeout(() => {
      $('example').value = '';
      setText($('scene-text').value);
    }, 300);
  });
  $('format').addEventListener('click', () => state.scene && setText(state.text, { format: true, adopt: false }));
  $('t0').addEventListener('input', (e) => {
    state.t0Index = Number(e.target.value);
    state.results = [];
    showT0();
    clearError();
    draw();
    schedule();
  });
  for (const slot of ['a', 'b']) {
    $('model-' + slot).addEventListener('change', () => {
      showModel(slot);
      schedule();
    });
  }
  for (const id of ['num-samples', 'seed']) $(id).addEventListener('change', schedule);
  $('auto').addEventListener('change', schedule);
  $('predict').addEventListener('click', predict);
  $('horizon').addEventListener('input', (e) => {
    state.horizon = Number(e.target.value);
    drawHorizon();
  });
  $('play').addEventListener('click', togglePlay);
  $('draw-plan').addEventListener('click', toggleDrawing);
  $('clear-plans').addEventListener('click', () => setPlans([]));
  $('plans-text').addEventListener('input', () => {
    readPlans();
    draw();
    schedule();
  });
  $('show-conflicts').addEventListener('change', schedule);
  $('alternatives-text').addEventListener('input', () => {
    readAlternatives();
    draw();
    schedule();
  });
  $('alternative').addEventListener('change', (e) => {
    state.shown = Number(e.target.value);
    listAlternatives();
    draw();
  });
  $('conflicts').addEventListener('mouseover', (e) => {
    const row = e.target.closest('tr[data-ped]');
    if (row && row.dataset.ped !== '-1') highlight(row.dataset.ped, e);
  });
  $('conflicts').addEventListener('mouseout', unhighlight);
  $('fit').addEventListener('click', () => {
    state.userMoved = false;
    fit();
  });
  setupView();
  setupDrop();
}

// Counted on the body too, so that the browser test fails on any script error of the page.
function bug(message) {
  document.body.dataset.bugs = String(Number(document.body.dataset.bugs || 0) + 1);
  showLocalError(`viewer bug: ${message}`);
}
window.addEventListener('error', (e) => bug(e.message));
window.addEventListener('unhandledrejection', (e) => bug(e.reason && e.reason.message ? e.reason.message : e.reason));

setup();
applyView();
// The key of this tab, kept across reloads of the page but not beyond the tab; the models once it changes.
$('api-key').value = sessionStorage.getItem(KEY_STORE) || '';
$('api-key').addEventListener('change', () => {
  sessionStorage.setItem(KEY_STORE, $('api-key').value.trim());
  if (!state.models.length) {
    loadModels()
      .then(() => {
        clearError();
        $('example').value = 'typical';
        loadExample('typical');
      })
      .catch((e) => showLocalError(`cannot load the models: ${e.message}`));
  } else schedule();
});
$('show-modes').addEventListener('change', schedule);
loadModels()
  .then(() => {
    $('example').value = 'typical';
    loadExample('typical');
  })
  .catch((e) => showLocalError(`cannot load the models: ${e.message}`));
