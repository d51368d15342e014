// tetherlab's run browser (`tetherlab serve RUNS_DIR`): the runs and
// campaigns under a directory; a run's figures, summary, events, and its
// recording with the tracked markers drawn over it. Read-only.
"use strict";

const $ = (id) => document.getElementById(id);
// What the page has shown; read by the browser test.
const seen = { runs: 0, campaigns: 0, selected: null, figures: 0, summary: null, events: 0, framesShown: 0, lastFrame: null };
window.browse = seen;

const deg = (r) => (r === null || r === undefined ? "–" : ((r * 180) / Math.PI).toFixed(2));
const pair = (p) => `${deg(p[0])}, ${deg(p[1])}`;
const q = (o) => new URLSearchParams(o).toString();
const el = (tag, props = {}, ...kids) => {
  const e = Object.assign(document.createElement(tag), props);
  e.append(...kids);
  return e;
};

let catalogue = null;
async function load() {
  catalogue = await (await fetch("/api/catalogue")).json();
  const body = $("runs").tBodies[0];
  body.replaceChildren();
  for (const r of catalogue.runs) {
    const tr = body.insertRow();
    tr.className = "run";
    tr.dataset.id = r.id;
    tr.insertCell().textContent = r.name;
    tr.insertCell().textContent = r.date_utc;
    tr.insertCell().textContent = r.kind;
    tr.insertCell().append(el("span", { className: `status ${r.status}`, textContent: r.status, title: r.reason || "" }));
    tr.insertCell().textContent = pair(r.theta_tf_rad);
    tr.insertCell().textContent = pair(r.residual_amplitude_rad);
    for (const c of [...tr.cells].slice(4)) c.className = "num";
    tr.onclick = () => { location.hash = q({ run: r.id }); };
  }
  $("campaigns").replaceChildren(...catalogue.campaigns.map((c) =>
    el("li", {}, el("a", { href: `#${q({ campaign: c.id })}`, textContent: c.id || "(this directory)" }))));
  seen.runs = catalogue.runs.length;
  seen.campaigns = catalogue.campaigns.length;
  route();
}

function route() {
  const h = new URLSearchParams(location.hash.slice(1));
  if (h.has("run")) showRun(catalogue.runs.find((r) => r.id === h.get("run")));
  else if (h.has("campaign")) showCampaign(catalogue.campaigns.find((c) => c.id === h.get("campaign")));
}
window.addEventListener("hashchange", route);

const fileUrl = (id, name) => `/api/file?${q({ id, name })}`;
function figure(id, name) {
  const img = el("img", { className: "figure", alt: name, src: fileUrl(id, name) });
  img.onload = () => { seen.figures += 1; };
  return img;
}

async function showRun(r) {
  stopPlayer();
  for (const tr of $("runs").tBodies[0].rows) tr.classList.toggle("selected", tr.dataset.id === r?.id);
  const d = $("detail");
  if (!r) { d.replaceChildren(el("p", { textContent: "No such run." })); return; }
  seen.selected = r.id;
  seen.figures = 0;
  d.replaceChildren(
    el("h2", {}, `${r.name} `, el("span", { className: `status ${r.status}`, textContent: r.status })),
    el("p", { id: "reason", textContent: r.reason || "" }),
  );
  if (r.video) d.append(el("h2", { textContent: "Recording, with the tracked markers" }), player(r.id));
  d.append(el("h2", { textContent: "Figures" }), ...r.figures.map((f) => figure(r.id, f)));
  const summary = await (await fetch(fileUrl(r.id, "summary.json"))).json();
  seen.summary = summary;
  d.append(el("h2", {}, "summary.json ", el("a", { href: fileUrl(r.id, "summary.json"), textContent: "(file)" })),
    el("pre", { textContent: JSON.stringify(summary, null, 1) }));
  d.append(el("h2", { textContent: "Events (events.jsonl)" }), await events(r.id));
}

async function events(id) {
  const box = el("div", { id: "events" });
  const r = await fetch(fileUrl(id, "events.jsonl"));
  if (!r.ok) { box.textContent = "no events.jsonl"; return box; }
  const t = el("table");
  for (const line of (await r.text()).split("\n").filter((l) => l.startsWith("{"))) {
    let e;
    try { e = JSON.parse(line); } catch { continue; }
    const f = e.fields || {};
    const extra = Object.entries(f).filter(([k]) => k !== "message").map(([k, v]) => `${k}=${v}`).join(" ");
    const tr = t.insertRow();
    tr.className = e.level;
    tr.insertCell().textContent = (e.timestamp || "").slice(11, 23);
    tr.insertCell().textContent = e.level;
    tr.insertCell().textContent = `${f.message || ""} ${extra}`;
    seen.events += 1;
  }
  box.append(t);
  return box;
}

function showCampaign(c) {
  stopPlayer();
  const d = $("detail");
  if (!c) { d.replaceChildren(el("p", { textContent: "No such campaign." })); return; }
  seen.selected = c.id;
  seen.figures = 0;
  d.replaceChildren(el("h2", { textContent: `Campaign ${c.id}` }), markdownTable(c.table_md),
    el("h2", { textContent: "Figures" }), ...c.figures.map((f) => figure(c.id, f)));
}

// campaign.md: its pipe tables as tables, other lines as paragraphs.
function markdownTable(md) {
  const box = el("div");
  let table = null;
  for (const line of md.split("\n")) {
    if (line.trim().startsWith("|")) {
      const cells = line.trim().replace(/^\||\|$/g, "").split("|").map((s) => s.trim());
      if (cells.every((s) => /^:?-+:?$/.test(s))) continue;
      if (!table) { table = el("table"); box.append(table); }
      const tr = table.insertRow();
      for (const s of cells) tr.append(el(table.rows.length === 1 ? "th" : "td", { textContent: s }));
    } else {
      table = null;
      if (line.trim()) box.append(el("p", { textContent: line.replace(/^#+\s*/, "") }));
    }
  }
  return box;
}

// The recording: frames fetched one by one at up to 10 per second, the
// markers tracked on each drawn over it (a gap says so).
let playing = null;
function stopPlayer() { if (playing) clearTimeout(playing.timer); playing = null; }
function player(id) {
  const img = el("img", { alt: "recording" });
  const overlay = el("canvas");
  const slider = el("input", { type: "range", min: 0, max: 0, value: 0 });
  const label = el("span", { textContent: "" });
  const button = el("button", { textContent: "pause" });
  const state = { id, k: 0, frames: 1, paused: false, timer: null };
  playing = state;
  async function show(k) {
    const r = await fetch(`/api/frame?${q({ id, k })}`);
    if (!r.ok || playing !== state) return false;
    state.frames = Number(r.headers.get("x-frames")) || 1;
    slider.max = state.frames - 1;
    slider.value = k;
    const url = URL.createObjectURL(await r.blob());
    await new Promise((ok) => { img.onload = ok; img.onerror = ok; img.src = url; });
    URL.revokeObjectURL(url);
    drawTrackedMarkers(overlay, img, JSON.parse(r.headers.get("x-markers") || "[null,null]"));
    const t = Number(r.headers.get("x-t-s"));
    label.textContent = `frame ${r.headers.get("x-frame")}  t ${t.toFixed(2)} s  (${k + 1} of ${state.frames})`;
    seen.framesShown += 1;
    seen.lastFrame = Number(r.headers.get("x-frame"));
    return true;
  }
  async function tick() {
    if (playing !== state) return;
    if (!state.paused) {
      await show(state.k);
      state.k = (state.k + 3) % state.frames;
    }
    state.timer = setTimeout(tick, 100);
  }
  button.onclick = () => { state.paused = !state.paused; button.textContent = state.paused ? "play" : "pause"; };
  slider.oninput = () => { state.k = Number(slider.value); show(state.k); };
  tick();
  return el("div", {}, el("div", { id: "player" }, img, overlay), el("div", { id: "controls" }, button, slider, label));
}

load();
