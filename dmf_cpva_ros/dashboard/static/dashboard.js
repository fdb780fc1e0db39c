// dmf_cpva_ros order-tracking dashboard: Server-Sent Events from the node -> uPlot charts.
// Everything here is served by the node itself; window.__dash exposes the plotted arrays
// (and the receive / paint times of every estimate) to tests.
'use strict';

const D = window.__dash = {
  cfg: null, runs: [], plots: {}, lat: [], draws: [], events: 0, lastEventMs: 0,
  connected: false, status: null, diagnostics: [], pending: [],
};
const F = {t: 0, rpm: 1, flags: 2, ov8: 3, ov10: 4};
const COLOURS = ['#d62728', '#1f77b4', '#2ca02c', '#9467bd', '#ff7f0e', '#8c564b',
                 '#e377c2', '#17becf'];
const MAX_LAT = 50000;
const now = () => performance.timeOrigin + performance.now();

// ---- runs: column arrays, flagged estimates as gaps (null) in the plotted curves ----------
function newRun(r) {
  const n = r.orders.length;
  const run = {id: r.id, label: r.label, orders: r.orders, mapOrders: r.map_orders,
               rpmBin: r.rpm_bin, nFields: r.fields.length,
               t: [], rpm: [], flags: [], ov8: [], ov10: [],
               a8: [], a10: [], att: [], recv: [],
               st: [], srp: [], srg: [], map: new Map(),
               lo: Infinity, hi: -Infinity, tSum: 0, nOk: 0};   // clean estimates' rpm range
  for (let j = 0; j < n; j++) { run.a8.push([]); run.a10.push([]); run.att.push([]); }
  addEst(run, r.est || [], r.recv || []);
  addSpeed(run, r.speed || []);
  addMap(run, r.map || []);
  return run;
}

function addEst(run, rows, recv) {
  for (let i = 0; i < rows.length; i++) {
    const v = rows[i];
    const ok = v[F.flags] === 0;
    if (ok && v[F.rpm] != null) {
      run.lo = Math.min(run.lo, v[F.rpm]); run.hi = Math.max(run.hi, v[F.rpm]);
      run.tSum += v[F.t]; run.nOk++;
    }
    run.t.push(v[F.t]); run.rpm.push(v[F.rpm]); run.flags.push(v[F.flags]);
    run.ov8.push(ok ? v[F.ov8] : null); run.ov10.push(ok ? v[F.ov10] : null);
    for (let j = 0; j < run.orders.length; j++) {
      run.a8[j].push(ok ? v[5 + 3 * j] : null);
      run.a10[j].push(ok ? v[6 + 3 * j] : null);
      run.att[j].push(ok ? v[7 + 3 * j] : null);
    }
    run.recv.push(recv[i]);
  }
}

function addSpeed(run, rows) {
  for (const v of rows) { run.st.push(v[0]); run.srp.push(v[1]); run.srg.push(v[2]); }
}

function addMap(run, cells) {
  for (const c of cells) run.map.set(c[0], c.slice(1));
}

const cur = () => D.runs[D.runs.length - 1];
// x of the order cuts and the attenuation: rpm, or time for a run at one speed (its clean
// estimates spanning less than steady_span_rpm, as the tables tell idle from a run-up); a
// run-up starts at one speed and turns to rpm once it has swept that much, never back
const xMode = (run) => (run && run.nOk && run.hi - run.lo < D.cfg.steady_span_rpm
  ? 'time' : 'rpm');
const prev = () => (D.runs.length > 1 ? D.runs[0] : null);

// ---- plotting --------------------------------------------------------------------------
// lines in data order (order cuts are not sorted in rpm), broken at null / non-positive
// and where the time between two points (the data's third array, when given) exceeds both
// GAP_S and 4 times their usual spacing: a stretch with no estimates (a tracker restarted
// mid-run, a paused source) is a gap, not a straight line across a speed range never
// measured.  s.pieces: the strokes drawn
const GAP_S = 0.5;
function gapLimit(ts) {
  const n = ts.length, step = Math.max(1, Math.floor(n / 200)), d = [];
  for (let i = step; i < n; i += step) {
    const a = ts[i - 1], b = ts[i];
    if (a != null && b != null && b > a) d.push(b - a);
  }
  d.sort((a, b) => a - b);
  return Math.max(GAP_S, d.length ? 4 * d[d.length >> 1] : 0);
}
function linePath(u, si) {
  const s = u.series[si];
  const xs = u.data[si][0], ys = u.data[si][1], ts = u.data[si][2];
  const sx = s.facets[0].scale, sy = s.facets[1].scale;
  const log = u.scales[sy].distr === 3;
  const p = new Path2D();
  const gap = ts ? gapLimit(ts) : Infinity;
  let pen = false, lx = NaN, ly = NaN, lt = null, pieces = 0;
  for (let i = 0; i < xs.length; i++) {
    const x = xs[i], y = ys[i];
    if (ts) {
      const t = ts[i];
      if (t != null && lt != null && t - lt > gap) pen = false;
      if (t != null) lt = t;
    }
    if (x == null || y == null || (log && y <= 0)) { pen = false; continue; }
    const px = Math.round(u.valToPos(x, sx, true) * 2) / 2;
    const py = Math.round(u.valToPos(y, sy, true) * 2) / 2;
    if (!pen) { p.moveTo(px, py); pen = true; pieces++; }
    else if (px !== lx || py !== ly) p.lineTo(px, py);
    lx = px; ly = py;
  }
  s.pieces = pieces;
  return {stroke: p, fill: null, clip: null, band: null, gaps: null, flags: 0};
}
const noPath = () => null;

function lineSeries(label, colour, dash, width) {
  return {label, stroke: colour, width: width || 1.5, dash: dash || undefined,
          paths: linePath, points: {show: false},
          facets: [{scale: 'x', auto: true}, {scale: 'y', auto: true}]};
}
// markers (the paper's points): circles drawn as the series' path
function markerPath(u, si) {
  const s = u.series[si];
  const xs = u.data[si][0], ys = u.data[si][1];
  const p = new Path2D(), r = 5;
  for (let i = 0; i < xs.length; i++) {
    if (xs[i] == null || ys[i] == null) continue;
    const px = u.valToPos(xs[i], s.facets[0].scale, true);
    const py = u.valToPos(ys[i], s.facets[1].scale, true);
    p.moveTo(px + r, py);
    p.arc(px, py, r, 0, 2 * Math.PI);
  }
  return {stroke: p, fill: p, clip: null, band: null, gaps: null, flags: 0};
}
function markerSeries(label, colour, fill) {
  return {label, stroke: colour, fill: fill || colour, width: 2, paths: markerPath,
          points: {show: false},
          facets: [{scale: 'x', auto: true}, {scale: 'y', auto: true}]};
}

function makePlot(id, xlabel, ylabel, series, opts) {
  const el = document.getElementById(id);
  // as wide as its panel, however narrow (a 300 px minimum ran under the next panel)
  const width = el.clientWidth || 600;
  const o = Object.assign({
    mode: 2, width, height: 260, series: [{}].concat(series),
    scales: {x: {time: false}, y: {}}, legend: {live: false},
    cursor: {drag: {x: true, y: false}}, pxAlign: 0,
    axes: [{label: xlabel, labelSize: 18, size: 36},
           {label: ylabel, labelSize: 18, size: 60}],
  }, opts || {});
  const empty = [null].concat(series.map(() => [[], []]));
  if (D.plots[id]) D.plots[id].destroy();
  el.innerHTML = '';
  D.plots[id] = new uPlot(o, empty, el);
  D.plots[id].__series = series.map(s => s.label);
  return D.plots[id];
}

function orderName(k) { return `${k % 1 === 0 ? k.toFixed(0) : k}`; }
function ordinal(k) {
  const s = orderName(k);
  return s + ({1: 'st', 2: 'nd', 3: 'rd'}[s] || 'th');
}

// the tables' rule (paper/attenuation.py detect_condition): clean estimates spanning
// steady_span_rpm or more are a run-up (also one stopped early or a run-down); within it, at
// idle speed an idle run, else a steady one, for which the paper has no vehicle-test value
function paperMode(run, P) {
  let lo = Infinity, hi = -Infinity, s = 0, n = 0;
  run.rpm.forEach((r, i) => {
    if (run.flags[i] !== 0 || r == null) return;
    if (r < lo) lo = r;
    if (r > hi) hi = r;
    s += r; n++;
  });
  if (!n) return null;
  if (hi - lo >= P.steady_span_rpm) return 'runup';
  return s / n >= P.idle_rpm[0] && s / n <= P.idle_rpm[1] ? 'idle' : 'steady';
}

// the paper's J8 -> J10 attenuation applied to this run's J8 2nd order: where the paper's
// J10 would lie (the paper tabulates attenuations only); the same +-30 rpm band as report.py
function meanNear(run, ys, rpm, band) {
  let s = 0, n = 0;
  for (let i = 0; i < run.rpm.length; i++) {
    if (ys[i] != null && Math.abs(run.rpm[i] - rpm) <= band) { s += ys[i]; n++; }
  }
  return n >= 2 ? s / n : null;
}

function paperPoints(run) {
  const P = D.cfg && D.cfg.paper;
  const j2 = run ? run.orders.indexOf(2) : -1;
  if (!P || j2 < 0) return null;
  const mode = paperMode(run, P);
  let pts = [];
  if (mode === 'idle') {
    let s = 0, n = 0;
    run.rpm.forEach((r, i) => { if (run.flags[i] === 0) { s += r; n++; } });
    pts = [[s / n, P.idle_attenuation_pct.order2, P.steady_span_rpm]];
  } else if (mode === 'runup') {
    pts = P.runup_attenuation_pct.map(([r, p]) => [r, p, 30]);
  }
  const att = [[], []], j10 = [[], []];
  for (const [r, p, band] of pts) {
    att[0].push(r); att[1].push(p);
    const a8 = meanNear(run, run.a8[j2], r, band);
    if (a8 != null) { j10[0].push(r); j10[1].push(a8 * (1 - p / 100)); }
  }
  return {att, j10, damper: P.damper, mode};
}

function buildPlots() {
  const run = cur();
  const orders = run.orders;
  const hasPrev = !!prev();
  const paper = D.cfg && D.cfg.paper && orders.includes(2);
  const cutSeries = (ch) => {
    const s = [];
    orders.forEach((k, j) => {
      const c = COLOURS[j % COLOURS.length];
      if (hasPrev) s.push(lineSeries(`${ordinal(k)} order, ${prev().label}`, c + '66', [4, 3], 1));
      s.push(lineSeries(`${ordinal(k)} order, ${run.label}`, c, null, 1.6));
    });
    if (ch === 10 && paper) {
      s.push(markerSeries(`paper ${D.cfg.paper.damper}: J8 x (1 - paper attenuation)`,
                          '#000', '#fff'));
    }
    return s;
  };
  const logY = {scales: {x: {time: false}, y: {distr: 3}}};
  D.xMode = xMode(run);
  const xl = D.xMode === 'time'
    ? `time [s] (at one speed, ${((run.lo + run.hi) / 2).toFixed(0)} rpm)` : 'engine speed [rpm]';
  makePlot('cut8', xl, 'amplitude J8 [rad/s²]', cutSeries(8), logY);
  makePlot('cut10', xl, 'amplitude J10 [rad/s²]', cutSeries(10), logY);
  const attS = [];
  orders.forEach((k, j) => {
    const c = COLOURS[j % COLOURS.length];
    if (hasPrev) attS.push(lineSeries(`${ordinal(k)} order, ${prev().label}`, c + '66', [4, 3], 1));
    attS.push(lineSeries(`${ordinal(k)} order, ${run.label}`, c, null, 1.6));
  });
  if (paper) attS.push(markerSeries(`paper vehicle test (${D.cfg.paper.damper})`, '#000'));
  makePlot('att', xl, 'attenuation J8 → J10 [%]', attS);
  const rpmS = [];
  if (hasPrev) {
    rpmS.push(lineSeries(`primary J8, ${prev().label}`, '#d6272866', [4, 3], 1));
    rpmS.push(lineSeries(`gearbox J10, ${prev().label}`, '#1f77b466', [4, 3], 1));
  }
  rpmS.push(lineSeries(`primary J8, ${run.label}`, '#d62728', null, 3));
  rpmS.push(lineSeries(`gearbox J10, ${run.label}`, '#1f77b4', null, 1.2));
  makePlot('rpm', 'time [s]', 'speed [rpm]', rpmS);
  const ovS = [];
  if (hasPrev) {
    ovS.push(lineSeries(`J8, ${prev().label}`, '#d6272866', [4, 3], 1));
    ovS.push(lineSeries(`J10, ${prev().label}`, '#1f77b466', [4, 3], 1));
  }
  ovS.push(lineSeries(`J8, ${run.label}`, '#d62728'));
  ovS.push(lineSeries(`J10, ${run.label}`, '#1f77b4'));
  makePlot('ov', 'time [s]', 'overall, half p-p [rad/s²]', ovS, logY);
  makePlot('map', 'engine speed [rpm]', 'order [-]',
           [{label: 'cells', paths: noPath, points: {show: false},
             facets: [{scale: 'x', auto: true}, {scale: 'y', auto: true}]}],
           {legend: {show: false}, hooks: {draw: [drawMap]}});
}

// ---- order map: rpm bins x orders, colour = log10 amplitude -------------------------------
const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];
function viridis(f) {
  f = Math.min(1, Math.max(0, f)) * (VIRIDIS.length - 1);
  const i = Math.min(VIRIDIS.length - 2, Math.floor(f)), w = f - i;
  const c = VIRIDIS[i].map((v, k) => Math.round(v + w * (VIRIDIS[i + 1][k] - v)));
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}

function mapRange(run, ch) {
  const n = run.mapOrders.length;
  let hi = -Infinity;
  for (const v of run.map.values()) {
    for (let j = 0; j < n; j++) {
      const a = v[ch * n + j];
      if (a != null && a > 0) hi = Math.max(hi, Math.log10(a));
    }
  }
  return [hi - 3, hi];        // three decades
}

function drawMap(u) {
  const run = cur();
  if (!run || !run.map.size) return;
  const ch = +document.getElementById('map-ch').value;
  const n = run.mapOrders.length;
  const [lo, hi] = mapRange(run, ch);
  const ks = run.mapOrders, dk = n > 1 ? ks[1] - ks[0] : 1;
  const ctx = u.ctx;
  ctx.save();
  ctx.beginPath();
  ctx.rect(u.bbox.left, u.bbox.top, u.bbox.width, u.bbox.height);
  ctx.clip();
  for (const [b, v] of run.map) {
    const x0 = u.valToPos(b, 'x', true), x1 = u.valToPos(b + run.rpmBin, 'x', true);
    for (let j = 0; j < n; j++) {
      const a = v[ch * n + j];
      if (a == null || !(a > 0)) continue;
      const y0 = u.valToPos(ks[j] - dk / 2, 'y', true), y1 = u.valToPos(ks[j] + dk / 2, 'y', true);
      ctx.fillStyle = viridis((Math.log10(a) - lo) / (hi - lo));
      ctx.fillRect(Math.min(x0, x1), Math.min(y0, y1), Math.abs(x1 - x0) + 0.5,
                   Math.abs(y1 - y0) + 0.5);
    }
  }
  ctx.restore();
  // two significant figures as a plain number: toPrecision alone read '3.2e+2'
  const sig2 = (v) => String(Number(v.toPrecision(2)));
  document.getElementById('map-lo').textContent = sig2(Math.pow(10, lo));
  document.getElementById('map-hi').textContent = sig2(Math.pow(10, hi));
}

function drawScale() {
  const c = document.getElementById('map-scale'), ctx = c.getContext('2d');
  for (let x = 0; x < c.width; x++) { ctx.fillStyle = viridis(x / (c.width - 1)); ctx.fillRect(x, 0, 1, c.height); }
}

// ---- data -> plots ----------------------------------------------------------------------
function plotData() {
  const run = cur(), old = prev();
  const orders = run.orders;
  const xk = D.xMode === 'time' ? 't' : 'rpm';
  const cut = (key) => {
    const d = [null];
    orders.forEach((k, j) => {
      if (old) d.push(old.orders.length > j ? [old[xk], old[key][j], old.t] : [[], []]);
      d.push([run[xk], run[key][j], run.t]);
    });
    return d;
  };
  const paper = paperPoints(run);
  if (paper && xk === 't') {        // the idle point at the middle of the run's clean estimates
    for (const p of [paper.att, paper.j10]) p[0] = p[0].map(() => run.tSum / run.nOk);
  }
  const d8 = cut('a8'), d10 = cut('a10'), dAtt = cut('att');
  if (D.plots.cut10.series.length > d10.length) d10.push(paper ? paper.j10 : [[], []]);
  if (D.plots.att.series.length > dAtt.length) dAtt.push(paper ? paper.att : [[], []]);
  // (x is the time here: it is also what breaks the lines at a gap)
  const two = (xs, a, b, o, oa, ob) => (old ? [null, [o, oa, o], [o, ob, o], [xs, a, xs],
                                               [xs, b, xs]]
                                             : [null, [xs, a, xs], [xs, b, xs]]);
  const dRpm = two(run.st, run.srp, run.srg, old && old.st, old && old.srp, old && old.srg);
  const dOv = two(run.t, run.ov8, run.ov10, old && old.t, old && old.ov8, old && old.ov10);
  const keys = [...run.map.keys()];
  const ks = run.mapOrders, dk = ks.length > 1 ? ks[1] - ks[0] : 1;
  const dMap = keys.length
    ? [null, [[Math.min(...keys), Math.max(...keys) + run.rpmBin],
              [ks[0] - dk / 2, ks[ks.length - 1] + dk / 2]]]
    : [null, [[], []]];
  return {cut8: d8, cut10: d10, att: dAtt, rpm: dRpm, ov: dOv, map: dMap};
}

// Events are drawn as they arrive (the server sends at most update_hz a second); events that
// arrive while the page is still busy are drawn together.  The order map, the costliest
// panel, is redrawn at most 4 times a second.
const dirty = {est: false, speed: false, map: false};
let frame = 0, mapDrawn = 0;
function schedule(rows, arrived, what) {
  for (const r of rows) D.pending.push([r[0], r[1], arrived]);
  for (const k of what) dirty[k] = true;
  if (!frame) frame = setTimeout(drawNow, 0);
}

function drawNow() {
  frame = 0;
  if (xMode(cur()) !== D.xMode) {   // the run left its speed (or came to one): new x axes
    buildPlots();
    dirty.est = dirty.speed = dirty.map = true;
    mapDrawn = 0;
  }
  const data = plotData();
  const ids = [];
  if (dirty.est) ids.push('cut8', 'cut10', 'att', 'ov');
  if (dirty.speed) ids.push('rpm');
  if (dirty.map && now() - mapDrawn >= 250) { ids.push('map'); mapDrawn = now(); dirty.map = false; }
  dirty.est = dirty.speed = false;
  for (const id of ids) D.plots[id].setData(data[id]);
  if (ids.length) { showStatus(); showNow(); showDiagnostics(); }   // numbers with the curves
  const applied = now();
  D.draws.push(applied);
  if (D.draws.length > 4000) D.draws.splice(0, 2000);
  const drawn = D.pending;
  D.pending = [];
  requestAnimationFrame(() => {           // the next frame: the new curves are on screen
    const painted = now();
    for (const [t, recv, arrived] of drawn) D.lat.push([t, recv, painted, arrived, applied]);
    if (D.lat.length > MAX_LAT) D.lat.splice(0, D.lat.length - MAX_LAT);
  });
}
setInterval(() => { if (dirty.map && !frame) frame = setTimeout(drawNow, 0); }, 250);

// history: the first snapshot of a connection (a page loaded or reloaded mid-run) holds what
// the node received before the page was there; timed, it read 'receive -> screen 1630 ms'
// for seconds after a reload.  A new run's snapshot to a connected page is timed.
function onSnapshot(ev, history) {
  D.cfg = ev.config;
  D.runs = ev.runs.map(newRun);
  D.diagnostics = ev.diagnostics;
  buildPlots();
  const rows = [];
  const run = cur();
  if (!history) run.t.forEach((t, i) => rows.push([t, run.recv[i]]));
  mapDrawn = 0;
  schedule(rows, D.lastEventMs, ['est', 'speed', 'map']);
}

function onDelta(ev) {
  const run = cur();
  if (!run || ev.run !== run.id || ev.est.start !== run.t.length) { resync(); return; }
  addEst(run, ev.est.rows, ev.est.recv);
  addSpeed(run, ev.speed.rows);
  addMap(run, ev.map);
  if (ev.diagnostics) D.diagnostics = ev.diagnostics;
  const what = [];
  if (ev.est.rows.length) what.push('est');
  if (ev.speed.rows.length) what.push('speed');
  if (ev.map.length) what.push('map');
  if (what.length) schedule(ev.est.rows.map((v, i) => [v[0], ev.est.recv[i]]), D.lastEventMs, what);
}

// ---- status, diagnostics ----------------------------------------------------------------
function badge(id, live, text, done) {
  const el = document.getElementById(id);
  el.className = 'badge ' + (live ? 'live' : done ? 'done' : 'stale');
  el.textContent = text;
}

function esc(s) {
  return String(s).replace(/[&<>"]/g, c => ({'&': '&amp;', '<': '&lt;', '>': '&gt;', '"': '&quot;'}[c]));
}

function showStatus() {
  const st = D.status;
  const connected = D.connected && now() - D.lastEventMs < 1500;
  badge('st-conn', connected, connected ? 'connected' : 'no connection');
  const s = st ? st.streams : {};
  // the ages of the last status, counted on since it came: with the node gone they stood still
  // ('no data (0.4 s ago)' for ever)
  const since = D.lastEventMs ? (now() - D.lastEventMs) / 1000 : 0;
  const age = (x) => (x && x.age_s != null ? ` (${(x.age_s + since).toFixed(1)} s ago)` : '');
  const live = (k) => connected && s[k] && s[k].live;
  // a bag replayed to its end: its streams ended, nothing is missing
  const done = (k) => connected && st && st.finished && s[k] && s[k].age_s != null;
  const state = (k, what) => (live(k) ? `${what} live` : done(k) ? `${what}: ${st.finished}`
                                                                  : `${what}: no data` + age(s[k]));
  badge('st-orders', live('orders'), state('orders', 'estimates'), done('orders'));
  badge('st-speeds', live('speeds'), state('speeds', 'speeds'), done('speeds'));
  // a bag replayed to its end: its diagnostics ended with it (it was a red 'none')
  badge('st-diag', live('diagnostics'), live('diagnostics') ? 'diagnostics live'
    : done('diagnostics') ? `diagnostics: ${st.finished}` : 'diagnostics: none',
        done('diagnostics'));
  const bag = st && st.source.startsWith('bag') && cur() && connected;
  const stale = !live('orders') && !(bag && cur().t.length);
  document.body.classList.toggle('stale', stale);
  // the speed and order-map panels follow /dmf/speeds (a tracker gone, the simulator on)
  document.body.classList.toggle('speeds-stale', !live('speeds') && !(bag && cur().st.length));
  if (st) document.getElementById('source').textContent =
    `source: ${st.source}${st.damper ? ', damper ' + st.damper : ''}`;
  const run = cur(), old = prev();
  if (run) document.getElementById('runs').textContent =
    `current: ${run.label} (${run.t.length} estimates)` + (old ? `, dashed: ${old.label}` : '');
  const t1 = now(), recent = D.draws.filter(x => t1 - x < 2000).length / 2;
  const lat = D.lat.slice(-200).map(x => x[2] - x[1]).sort((a, b) => a - b);
  const med = lat.length ? lat[Math.floor(lat.length / 2)].toFixed(0) + ' ms' : '-';
  document.getElementById('perf').textContent = `${recent.toFixed(0)} updates/s, receive -> screen ${med}`;
}

// the current values, readable: the current run's last clean estimate of every order
const FLAG_NAMES = ['dropout', 'gap / no signal', 'bad input', 'below minimum speed'];  // README
function num(v) { return v == null ? '-' : (Math.abs(v) >= 100 ? v.toFixed(0) : v.toPrecision(3)); }
function showNow() {
  const run = cur(), el = document.getElementById('now');
  if (!run || !run.t.length) { el.textContent = ''; return; }
  let i = run.t.length - 1;
  while (i >= 0 && run.flags[i] !== 0) i--;
  const last = run.flags[run.t.length - 1];
  const flagged = last ? ' | last estimate flagged: ' +
    FLAG_NAMES.filter((_, b) => last & (1 << b)).join(', ') : '';
  if (i < 0) { el.textContent = 'no clean estimate yet' + flagged; return; }
  const parts = run.orders.map((k, j) => `${ordinal(k)}: J8 ${num(run.a8[j][i])}, ` +
    `J10 ${num(run.a10[j][i])} rad/s², ${run.att[j][i] == null ? '-' : run.att[j][i].toFixed(1)} %`);
  el.textContent = `t ${run.t[i].toFixed(2)} s  ${run.rpm[i].toFixed(0)} rpm | ` +
    parts.join(' | ') + ` | overall J8 ${num(run.ov8[i])}, J10 ${num(run.ov10[i])} rad/s²` +
    flagged;
}

// a status not repeated for as long as the diagnostics stream takes to go stale is STALE, with
// its age: a killed tracker's last 'OK receiving' stayed green under a red 'diagnostics: none'
// (not so a bag replayed to its end: its last counters are its result)
function showDiagnostics() {
  const st = D.status;
  const ages = (st && st.diag_age_s) || {}, limit = 3 * ((st && st.stale_after_s) || 1);
  const rows = (D.diagnostics || []).map(s => {
    const since = D.lastEventMs ? (now() - D.lastEventMs) / 1000 : 0;   // as showStatus
    const age = ages[s.name] == null ? null : ages[s.name] + since;
    const old = age != null && age > limit && !st.finished;
    const level = old ? 3 : s.level;
    const message = old ? `no update for ${age.toFixed(0)} s (last: ${esc(s.message)})`
      : esc(s.message);
    return `<tr><td>${esc(s.name)}</td><td class="lvl${level}">${['OK', 'WARN', 'ERROR', 'STALE'][level] || level}</td>` +
      `<td>${message}</td><td>${Object.entries(s.values).map(([k, v]) =>
        `<span class="kv">${esc(k)} <b>${esc(v)}</b></span>`).join('')}</td></tr>`;
  });
  if (st) {
    const c = st.counts;
    rows.push(`<tr><td>order_dashboard</td><td class="lvl${c.malformed ? 1 : 0}">${c.malformed ? 'WARN' : 'OK'}</td>` +
      `<td>${st.errors.length ? '<span class="err">' + esc(st.errors[st.errors.length - 1]) + '</span>' : 'receiving'}</td>` +
      `<td>${Object.entries(c).map(([k, v]) => `<span class="kv">${esc(k)} <b>${v}</b></span>`).join('')}</td></tr>`);
  }
  const html = '<table><tr><th>status</th><th>level</th><th>message</th><th>values</th></tr>' + rows.join('') + '</table>';
  const el = document.getElementById('diag');
  if (el.__html !== html) { el.innerHTML = html; el.__html = html; }
}

// ---- connection -------------------------------------------------------------------------
let source = null;
function connect() {
  if (source) source.close();
  source = new EventSource('/api/events');
  // the first event of a connection (also of the browser's own reconnection): history
  let first = true;
  source.onopen = () => { D.connected = true; first = true; };
  source.onerror = () => { D.connected = false; showStatus(); };
  source.onmessage = (m) => {
    const ev = JSON.parse(m.data);
    D.events++;
    D.lastEventMs = now();
    D.connected = true;
    D.status = ev.status;
    if (ev.type === 'snapshot') onSnapshot(ev, first); else onDelta(ev);
    first = false;
  };
}
function resync() { connect(); }

document.getElementById('reset').onclick = () => fetch('/api/reset', {method: 'POST'});
document.getElementById('map-ch').onchange = () => D.plots.map && D.plots.map.redraw();
// the plots follow their panels' width.  A window resize is not the only change of it: a
// vertical scrollbar appearing (the diagnostics table growing) narrows the page without one,
// and the canvases kept their old width, overflowing their panels.  A ResizeObserver on the
// plots' container sees every change; the window's resize stays as the fallback (a browser
// without ResizeObserver).  Only a changed width is acted on, so a plot's own new size does
// not go round again.
function fitPlots() {
  for (const [id, u] of Object.entries(D.plots)) {
    const width = document.getElementById(id).clientWidth;
    if (width && width !== u.width) u.setSize({width, height: 260});   // 0: not laid out
  }
}
if (window.ResizeObserver) new ResizeObserver(fitPlots).observe(document.querySelector('main'));
window.addEventListener('resize', fitPlots);
setInterval(() => { showStatus(); showNow(); showDiagnostics(); }, 250);   // text: 4 a second
drawScale();
connect();
