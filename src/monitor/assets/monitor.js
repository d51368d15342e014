// tetherlab's live monitor: server-sent updates into uPlot charts, the
// camera's latest frame with its tracked markers, the link's health, the
// closed loop's re-plans, and the stop control.
"use strict";

const PHASES = ["connect", "verify", "slider", "spinup", "release", "transit", "observe", "stop"];
const token = new URLSearchParams(location.hash.slice(1)).get("token");
// What the page has seen; read by the browser test.
// markerLatencyMs: from each frame's exposure to its markers drawn (the
// last 2000); cameraLatencyMs: to its image shown (the last 200).
const seen = {
  frames: 0, lagged: 0, cameraFrames: 0, markersDrawn: 0, markersSuperseded: 0,
  markerLatencyMs: [], cameraLatencyMs: [], phases: [], replans: [], ended: null,
};
window.monitor = seen;
const $ = (id) => document.getElementById(id);

// The phase timeline.
for (const p of PHASES) {
  const s = document.createElement("span");
  s.textContent = p;
  s.dataset.phase = p;
  $("phases").appendChild(s);
}
function showPhase(phase) {
  // Phases only go forward: a status sampled just before a change is not drawn back.
  const now = PHASES.indexOf(seen.phase);
  if (now >= 0 && PHASES.indexOf(phase) >= 0 && PHASES.indexOf(phase) < now) return;
  if (seen.phase !== phase) seen.phases.push(phase);
  seen.phase = phase;
  const k = PHASES.indexOf(phase);
  for (const s of $("phases").children) {
    const i = PHASES.indexOf(s.dataset.phase);
    s.className = i === k ? "now" : (k >= 0 && i < k) || phase === "finished" ? "done" : "";
  }
}

// The charts: every source its own table, joined on time when drawn.
const okabe = ["#0072b2", "#d55e00", "#009e73", "#cc79a7", "#56b4e9", "#e69f00"];
const deg = (r) => (r === null || r === undefined ? null : (r * 180) / Math.PI);
const chartWidth = () => Math.max(420, $("charts").clientWidth - 10);
const model = [[], [], []];
const raw = [[], [], []];
const live = [[], [], []];
const commanded = [[], []];
const telemetry = [[], []];
const angles = new uPlot({
  title: "θ1, θ2 [deg]: camera (raw), live estimate, model", width: chartWidth(), height: 300,
  scales: { x: { time: false } },
  axes: [{ label: "run time [s]" }, {}],
  series: [
    {},
    { label: "θ1 model", stroke: okabe[0], dash: [2, 4] },
    { label: "θ2 model", stroke: okabe[1], dash: [2, 4] },
    { label: "θ1 raw", stroke: okabe[0], width: 0, points: { show: true, size: 3, fill: okabe[0] } },
    { label: "θ2 raw", stroke: okabe[1], width: 0, points: { show: true, size: 3, fill: okabe[1] } },
    { label: "θ1 live", stroke: okabe[0], width: 2 },
    { label: "θ2 live", stroke: okabe[1], width: 2 },
  ],
}, [[], [], [], [], [], [], []], $("angles"));
const l1 = new uPlot({
  title: "L1 [m]: commanded, from telemetry", width: chartWidth(), height: 180,
  scales: { x: { time: false } },
  axes: [{ label: "run time [s]" }, {}],
  series: [{}, { label: "commanded", stroke: okabe[3], dash: [4, 3] }, { label: "telemetry", stroke: okabe[2], width: 2 }],
}, [[], [], []], $("l1"));
seen.charts = { angles, l1 };
let redraw = false;
setInterval(() => {
  if (!redraw) return;
  redraw = false;
  angles.setData(uPlot.join([model, raw, live]));
  l1.setData(uPlot.join([commanded, telemetry]));
}, 250);

function push(table, t, ...ys) {
  const n = table[0].length;
  if (n && t < table[0][n - 1]) return; // out of order: drawn tables are sorted
  table[0].push(t);
  ys.forEach((y, i) => table[i + 1].push(y));
  redraw = true;
}

function onPlan(u) {
  model[0] = u.t_s;
  model[1] = u.theta_rad[0].map(deg);
  model[2] = u.theta_rad[1].map(deg);
  commanded[0] = u.t_s;
  commanded[1] = u.l1_m;
  seen.plan = u.t_s.length;
  redraw = true;
}

// Each frame's markers are drawn at the next animation frame over the
// camera's latest image (a frame superseded before then is counted, not drawn).
let pendingFrame = null;
function onFrame(u) {
  push(raw, u.t_s, deg(u.theta_rad[0]), deg(u.theta_rad[1]));
  seen.frames += 1;
  seen.lastFrame = u.frame;
  if (pendingFrame) seen.markersSuperseded += 1;
  else requestAnimationFrame(drawPendingFrame);
  pendingFrame = u;
}
function drawPendingFrame() {
  const u = pendingFrame;
  pendingFrame = null;
  if (!u || !img.naturalWidth) return;
  drawMarkers(u.markers);
  seen.markersDrawn += 1;
  seen.markerLatencyMs.push(Date.now() - u.exposure_unix_ms);
  if (seen.markerLatencyMs.length > 2000) seen.markerLatencyMs.shift();
}

const fmt = (x, d, unit) => (x === null || x === undefined || Number.isNaN(x) ? "–" : `${x.toFixed(d)} ${unit}`);
function onStatus(u) {
  $("state").textContent = `${u.phase}   t ${fmt(u.t_s, 2, "s")}   L1 ${fmt(u.l1_m, 4, "m")}`;
  showPhase(u.phase);
  if (u.t_s !== null) {
    if (u.theta_rad) push(live, u.t_s, deg(u.theta_rad[0]), deg(u.theta_rad[1]));
    if (u.l1_m !== null) push(telemetry, u.t_s, u.l1_m);
  }
  seen.status = u;
  health([
    ["host silence on the wire (last 0.1 s / longest)", `${fmt(u.host_silence_ms, 1, "ms")} / ${fmt(u.host_silence_max_ms, 1, "ms")}`],
    ["frames retransmitted", u.retransmitted === null ? "–" : String(u.retransmitted)],
    ["reel segments queued on the MCU", String(u.reel_queue)],
    ["streaming jitter (latest wake-up)", fmt(u.jitter_ms, 2, "ms")],
    ["camera to estimate", fmt(u.estimate_latency_ms, 1, "ms")],
    ["exposure to markers on this page (p99)", fmt(p99(seen.markerLatencyMs), 0, "ms")],
    ["exposure to image on this page (p99)", fmt(p99(seen.cameraLatencyMs), 0, "ms")],
    ["telemetry age at arrival", fmt(u.telemetry_age_ms, 1, "ms")],
    ["frames tracked", String(u.frames)],
    ["updates this page lost (slow page)", String(seen.lagged)],
  ]);
}

function p99(xs) {
  if (!xs.length) return NaN;
  const s = [...xs].sort((a, b) => a - b);
  return s[Math.min(s.length - 1, Math.floor(0.99 * s.length))];
}

function health(rows) {
  const t = $("health");
  t.replaceChildren();
  for (const [k, v] of rows) {
    const tr = t.insertRow();
    tr.insertCell().textContent = k;
    tr.insertCell().textContent = v;
  }
}

// The run's log events: re-plans in their own list, warnings and errors below.
function onEvent(e) {
  const f = e.fields || {};
  const msg = f.message || "";
  if (msg === "state" && f.phase) {
    showPhase(String(f.phase).toLowerCase());
  } else if (msg.startsWith("re-plan")) {
    const accepted = msg === "re-plan in force";
    seen.replans.push({ accepted, cut_s: f.cut_s });
    const li = document.createElement("li");
    li.className = accepted ? "accepted" : "dropped";
    li.textContent = `cut ${fmt(f.cut_s, 2, "s")}: ${accepted ? `in force (solve ${fmt(f.solve_ms, 0, "ms")})` : `dropped, ${f.outcome || ""}`}`;
    $("replans").prepend(li);
  } else if (e.level === "WARN" || e.level === "ERROR") {
    const li = document.createElement("li");
    li.className = e.level.toLowerCase();
    const extra = Object.entries(f).filter(([k]) => k !== "message").map(([k, v]) => `${k}=${v}`).join(" ");
    li.textContent = `${e.level.toLowerCase()}: ${msg} ${extra}`;
    $("log").prepend(li);
    while ($("log").children.length > 30) $("log").lastChild.remove();
  }
}

// The camera: fetched when announced; its markers drawn on it.
const img = $("camera");
const overlay = $("overlay");
let fetching = false;
let wanted = null;
async function fetchCamera() {
  if (fetching) return;
  fetching = true;
  try {
    while (wanted !== null) {
      wanted = null;
      const r = await fetch("/camera.jpg", { cache: "no-store" });
      if (!r.ok) continue;
      const frame = Number(r.headers.get("x-frame"));
      const exposure = Number(r.headers.get("x-exposure-unix-ms"));
      const markers = JSON.parse(r.headers.get("x-markers") || "[null,null]");
      const url = URL.createObjectURL(await r.blob());
      await new Promise((ok) => { img.onload = ok; img.onerror = ok; img.src = url; });
      URL.revokeObjectURL(url);
      if (!seen.markersDrawn) drawMarkers(markers);
      if (frame !== seen.cameraFrame) seen.cameraFrames += 1;
      seen.cameraFrame = frame;
      seen.cameraLatencyMs.push(Date.now() - exposure);
      if (seen.cameraLatencyMs.length > 200) seen.cameraLatencyMs.shift();
    }
  } finally {
    fetching = false;
  }
}

const drawMarkers = (markers) => drawTrackedMarkers(overlay, img, markers);

// The updates.
const events = new EventSource("/events");
events.addEventListener("hello", (e) => { $("run").textContent = e.data; seen.connected = true; });
events.addEventListener("lagged", (e) => { seen.lagged += Number(e.data); });
events.onmessage = (m) => {
  const u = JSON.parse(m.data);
  switch (u.kind) {
    case "frame": onFrame(u); break;
    case "status": onStatus(u); break;
    case "camera": wanted = u.frame; fetchCamera(); break;
    case "plan": onPlan(u); break;
    case "event": onEvent(u.event); break;
    case "end":
      seen.ended = u.status;
      $("state").textContent = `run ${u.status}`;
      showPhase(u.status === "completed" ? "finished" : "stop");
      $("stop").disabled = true;
      events.close();
      break;
  }
};

// The stop control.
const stopButton = $("stop");
if (!token) {
  stopButton.disabled = true;
  $("message").textContent = "No stop token in this page's address: open the URL the terminal printed to have the stop button.";
}
stopButton.onclick = async () => {
  const r = await fetch("/stop", { method: "POST", headers: { "X-Tetherlab-Token": token || "" } });
  $("message").textContent = await r.text();
  seen.stopAnswer = r.status;
};
