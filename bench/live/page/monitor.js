// The live page: snapshots from /events (Server-Sent Events), drawn with plotly.js.
// Each snapshot carries only the new points of each series; the page keeps them all
// (up to the server's history) and draws the chosen window. A render is skipped while
// the previous one is still pending: a slow browser draws less often, it loses nothing.
"use strict";

const data = {};            // series key -> {t: [], v: []}
const stats = { updates: 0, times: [], delayMs: null, delays: [], rendered: 0 };
window.monitorStats = stats;
let last = null;
let pending = false;
let AXLES = [];             // 1..the vehicle's axle count, from the first snapshot
const COLORS = ["#1f77b4", "#ff7f0e", "#2ca02c", "#d62728", "#9467bd", "#8c564b", "#e377c2", "#17becf"];

function axlePanels(count) {  // one adhesion plot per axle of the vehicle on the bus
  if (AXLES.length === count) return;
  AXLES = Array.from({ length: count }, (_, k) => k + 1);
  document.getElementById("axle-plots").innerHTML =
    AXLES.map(i => `<div class="plot small" id="plot-mu${i}"></div>`).join("");
}

function windowSeconds() { return Number(document.getElementById("window").value); }

function append(series) {
  for (const [key, s] of Object.entries(series)) {
    const d = data[key] || (data[key] = { t: [], v: [] });
    for (let i = 0; i < s.t.length; i++) { d.t.push(s.t[i]); d.v.push(s.v[i]); }
  }
}

function windowed(key, t0) {
  const d = data[key];
  if (!d) return { x: [], y: [] };
  let lo = 0, hi = d.t.length;
  while (lo < hi) { const mid = (lo + hi) >> 1; if (d.t[mid] < t0) lo = mid + 1; else hi = mid; }
  return { x: d.t.slice(lo), y: d.v.slice(lo) };
}

function line(key, name, t0, extra) {
  return Object.assign({ type: "scatter", mode: "lines", name: name, ...windowed(key, t0) }, extra || {});
}

const LAYOUT = {
  margin: { l: 50, r: 10, t: 10, b: 30 }, legend: { orientation: "h", y: -0.18 }, showlegend: true,
};

function layout(ytitle, t1, extra) {
  const w = windowSeconds();
  return Object.assign({}, LAYOUT, {
    xaxis: { ticksuffix: " s", range: [Math.max(0, t1 - w), Math.max(w, t1)] },
    yaxis: { title: { text: ytitle } },
  }, extra || {});
}

function methodsOf(axle) {
  const out = [];
  for (const key of Object.keys(data)) {
    const m = key.match(/^mu_(.+?)(\d)$/);
    if (m && Number(m[2]) === axle && !["true", "avail_true", "avail_est"].includes(m[1])) out.push(m[1]);
  }
  return out.sort();
}

function render() {
  pending = false;
  const snap = last;
  if (!snap || snap.t === null) return;
  const t1 = snap.t, t0 = t1 - windowSeconds();
  const config = { displayModeBar: false, staticPlot: true };
  Plotly.react("plot-speed", [
    line("train_kmh", "train", t0, { line: { color: "#000", width: 2 } }),
    ...AXLES.map(i => line(`axle${i}_kmh`, `axle ${i}`, t0, { line: { color: COLORS[i - 1], width: 1 } })),
  ], layout("km/h", t1), config);
  Plotly.react("plot-pressure",
    AXLES.map(i => line(`pressure${i}`, `axle ${i}`, t0, { line: { color: COLORS[i - 1] } })),
    layout("kPa", t1), config);
  for (const i of AXLES) {
    const traces = [line(`mu_true${i}`, "true", t0, { line: { color: "#000", width: 2 } })];
    methodsOf(i).forEach((m, k) => traces.push(line(`mu_${m}${i}`, m, t0, { line: { color: COLORS[k] } })));
    traces.push(line(`mu_avail_true${i}`, "available (true)", t0, { line: { color: "#777", dash: "dot" } }));
    traces.push(line(`mu_avail_est${i}`, "available (est.)", t0, { line: { color: COLORS[5], dash: "dash" } }));
    Plotly.react(`plot-mu${i}`, traces, layout(`axle ${i} \u03bc`, t1), config);
  }
  stats.rendered += 1;
  if (snap.newest_frame_epoch) {
    stats.delayMs = Date.now() - 1000 * snap.newest_frame_epoch;
    stats.delays.push(stats.delayMs);
    if (stats.delays.length > 1000) stats.delays.shift();
    document.getElementById("delay").textContent = stats.delayMs.toFixed(0);
  }
}

function fmt(x, digits) { return x === null || x === undefined ? "-" : Number(x).toFixed(digits); }

function rows(id, items) {
  document.querySelector(`#${id} tbody`).innerHTML = items.map(cells =>
    "<tr>" + cells.map(c => `<td${c.cls ? ` class="${c.cls}"` : ""}>${c.text ?? c}</td>`).join("") + "</tr>").join("");
}

function tables(snap) {
  document.getElementById("time").textContent = fmt(snap.t, 1);
  document.getElementById("speed").textContent = fmt(snap.speed_kmh, 1);
  document.getElementById("mode").textContent = snap.mode;
  rows("valves", snap.axles.map((a, k) => [k + 1, { text: a.valve ?? "-", cls: a.valve }, a.wsp ? "active" : "-", fmt(a.pressure_kpa, 0)]));
  rows("wsp", snap.axles.map((a, k) => [k + 1, { text: a.wsp ? `acting (${a.valve})` : "idle", cls: a.wsp ? a.valve : "" },
    fmt(a.mu_true, 3), Object.entries(a.estimates).map(([m, v]) => `${m} ${fmt(v, 3)}`).join(", ") || "-"]));
  const errs = Object.entries(snap.errors);
  rows("errors", errs.length ? errs.map(([m, e]) => [m, fmt(e, 2)]) : [["-", "-"]]);
  rows("nodes", Object.entries(snap.nodes).map(([n, h]) => [n, { text: h.status, cls: h.status.split(" ")[0] },
    fmt(h.age_s, 2), h.outages ?? "-", h.rejected ?? "-", h.overruns ?? "-"]));
  rows("bus", Object.keys(snap.frames).map(s => [s, snap.frames[s], snap.rejected[s], fmt(100 * snap.bus_load[s], 1)]));
  rows("latency", Object.entries(snap.latency_ms).map(([d, ms]) => [d, fmt(ms, 2)]));
  const pb = document.getElementById("playback");
  pb.hidden = snap.mode !== "playback";
  if (snap.playback) {
    document.getElementById("pause").textContent = snap.playback.paused ? "resume" : "pause";
    const rate = document.getElementById("rate");
    if (!rate.dataset.synced) {  // the speed the playback started at (--speed)
      if (![...rate.options].some(o => Number(o.value) === snap.playback.speed)) rate.add(new Option(`${snap.playback.speed}x`, snap.playback.speed));
      rate.value = String(snap.playback.speed);
      rate.dataset.synced = "1";
    }
  }
}

function onSnapshot(event) {
  const snap = JSON.parse(event.data);
  axlePanels(snap.axles.length);
  append(snap.series);
  last = snap;
  stats.updates += 1;
  const now = performance.now();
  stats.times.push(now);
  while (stats.times.length && now - stats.times[0] > 2000) stats.times.shift();
  document.getElementById("rate-hz").textContent = (stats.times.length / 2).toFixed(1);
  tables(snap);
  if (!pending) { pending = true; requestAnimationFrame(render); }
}

function control(request) {
  return fetch("control", { method: "POST", headers: { "Content-Type": "application/json" }, body: JSON.stringify(request) });
}

document.getElementById("pause").addEventListener("click", () => control({ pause: !(last && last.playback && last.playback.paused) }));
document.getElementById("rate").addEventListener("change", e => control({ speed: Number(e.target.value) }));
document.getElementById("window").addEventListener("change", () => { if (!pending) { pending = true; requestAnimationFrame(render); } });

const source = new EventSource("events");
source.onmessage = onSnapshot;
source.onerror = () => { document.getElementById("mode").textContent = "disconnected"; };
