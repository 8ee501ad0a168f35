// graphmap live view: listens to /events (Server-Sent Events) and redraws with plotly.js.
// Message types (graphmap/live/feed.py): snapshot, point, status, final.
"use strict";
const state = { points: [], final: null, seq: 0 };
const font = { family: "DejaVu Sans, Arial, sans-serif", size: 15, color: "#111" };
const $ = (id) => document.getElementById(id);
const fmt = (x, d) => (x === null || x === undefined || !isFinite(x)) ? "\u2013" : Number(x).toFixed(d);

function planTraces() {
  // the band as one polygon per stretch with band edges (a jump of the estimate has none), null-separated
  const p = state.points, bx = [], by = [];
  let run = [];
  const flush = () => {
    if (run.length > 1) {
      bx.push(...run.map((q) => q.band_left_en_m[0]), ...run.map((q) => q.band_right_en_m[0]).reverse(), null);
      by.push(...run.map((q) => q.band_left_en_m[1]), ...run.map((q) => q.band_right_en_m[1]).reverse(), null);
    }
    run = [];
  };
  for (const q of p) { if (q.band_left_en_m && q.band_right_en_m) run.push(q); else flush(); }
  flush();
  const tr = [
    { x: bx, y: by, fill: "toself", mode: "lines", line: { width: 0 }, fillcolor: "rgba(31,119,180,0.20)", name: "\u00b12\u03c3 band", hoverinfo: "skip" },
    { x: p.map((q) => q.e_m), y: p.map((q) => q.n_m), mode: "lines", line: { color: "#1f77b4", width: 3 }, name: "live estimate" },
  ];
  if (p.length) {
    const q = p[p.length - 1];
    tr.push({ x: [q.e_m], y: [q.n_m], mode: "markers", marker: { size: 14, color: "#d62728" }, name: "probe now" });
  }
  if (state.final) tr.push({ x: state.final.e_m, y: state.final.n_m, mode: "lines", line: { color: "#2ca02c", width: 2, dash: "dot" }, name: "final estimate" });
  return tr;
}

function profileTraces() {
  const p = state.points.filter((q) => q.sigma_u_m !== null);
  const c = p.map((q) => q.chainage_m);
  const tr = [
    { x: c, y: p.map((q) => q.u_m - 2 * q.sigma_u_m), mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip" },
    { x: c, y: p.map((q) => q.u_m + 2 * q.sigma_u_m), mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: "rgba(31,119,180,0.20)", name: "\u00b12\u03c3 band", hoverinfo: "skip" },
    { x: state.points.map((q) => q.chainage_m), y: state.points.map((q) => q.u_m), mode: "lines", line: { color: "#1f77b4", width: 3 }, name: "live estimate" },
  ];
  if (state.final) {
    const f = state.final, i = f.sigma_u_m.map((s, k) => k).filter((k) => f.sigma_u_m[k] !== null);
    tr.push({ x: i.map((k) => f.chainage_m[k]), y: i.map((k) => f.u_m[k] - 2 * f.sigma_u_m[k]), mode: "lines", line: { width: 0 }, showlegend: false, hoverinfo: "skip" });
    tr.push({ x: i.map((k) => f.chainage_m[k]), y: i.map((k) => f.u_m[k] + 2 * f.sigma_u_m[k]), mode: "lines", line: { width: 0 }, fill: "tonexty", fillcolor: "rgba(44,160,44,0.25)", name: "final \u00b12\u03c3", hoverinfo: "skip" });
    tr.push({ x: f.chainage_m, y: f.u_m, mode: "lines", line: { color: "#2ca02c", width: 2, dash: "dot" }, name: "final estimate" });
  }
  return tr;
}

const layout = (title, xt, yt, equal) => ({
  title: { text: title, font: { size: 20 } }, font: font, margin: { l: 80, r: 20, t: 50, b: 65 },
  xaxis: { title: { text: xt }, zeroline: false, automargin: true },
  yaxis: Object.assign({ title: { text: yt }, zeroline: false, automargin: true }, equal ? { scaleanchor: "x", scaleratio: 1 } : {}),
  legend: { orientation: "h", y: -0.22, font: { size: 14 } }, uirevision: "keep",
});

let drawPending = false;
function draw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    Plotly.react("plan", planTraces(), layout("Plan", "east [m]", "north [m]", true), { displaylogo: false, responsive: true });
    Plotly.react("profile", profileTraces(), layout("Profile", "chainage [m]", "height up [m]", false), { displaylogo: false, responsive: true });
  });
}

function showPoint(q) {
  $("chainage").textContent = fmt(q.chainage_m, 2);
  $("speed").textContent = fmt(q.speed_m_per_s, 2);
  $("sigma-h").textContent = fmt(q.sigma_h_m, 3);
  $("sigma-v").textContent = fmt(q.sigma_u_m, 3);
  $("time").textContent = fmt(q.t_s, 1);
  $("latency").textContent = `${fmt(q.latency_ms, 0)} ms (this update ${fmt(q.update_ms, 0)} ms)`;
  $("slip-weight").textContent = fmt(q.robust_weight, 2);
}

function showStatus(s) {
  $("run").textContent = s.run; $("mode").textContent = s.mode;
  $("slip-alarm").hidden = !s.slip;
  $("recent-slip").hidden = s.slip || !s.recent_slip;
  const inGraph = new Set(s.fixes_in_graph);
  $("fixes").textContent = s.fixes_received.length ? s.fixes_received.map((n) => `${n} (${inGraph.has(n) ? "in the estimate" : "waiting for its time"})`).join(", ") : "none";
  const v = $("verdict"); v.textContent = s.verdict_so_far; v.className = "level " + s.level;
  $("message").textContent = s.message || "";
}

function handle(msg) {
  if (msg.type === "snapshot") {
    state.points = msg.points; state.final = msg.final;
    if (msg.points.length) showPoint(msg.points[msg.points.length - 1]);
    showStatus(msg.status);
  } else if (msg.type === "point") {
    const q = msg.point, last = state.points[state.points.length - 1];
    if (last && last.keyframe === q.keyframe) state.points[state.points.length - 1] = q; else state.points.push(q);
    showPoint(q);
  } else if (msg.type === "status") {
    showStatus(msg);
  } else if (msg.type === "final") {
    state.final = msg;
  }
  if (msg.seq) state.seq = msg.seq;
  draw();
}

function connect() {
  const es = new EventSource("/events");
  const c = $("connection");
  es.onopen = () => { c.textContent = "live"; c.className = "tag ok"; };
  es.onmessage = (ev) => handle(JSON.parse(ev.data));
  es.onerror = () => { c.textContent = state.final ? "finished (server stopped)" : "disconnected, retrying\u2026"; c.className = state.final ? "tag pending" : "tag fail"; };
}
draw();
connect();
