// The swarm web view: draws the frames of groundstation.web.view (live, from /api/frames)
// or of a recording (/api/replay, with a time slider). Plain JS and SVG: nothing from a CDN.
"use strict";

const SVG = "http://www.w3.org/2000/svg";
const HISTORY_S = 300;  // the plots' window, as the server keeps it
const VEL_AHEAD_S = 2;  // velocity arrows: where the UAV is in this many seconds
const token = new URLSearchParams(location.search).get("token");
const history = [];  // [t, formation error, C, min separation]
let view = {half: 20, n: 0, e: 0};  // map centre and half-width in metres (smoothed)

function el(tag, attrs, parent) {
  const node = document.createElementNS(SVG, tag);
  for (const [k, v] of Object.entries(attrs || {})) node.setAttribute(k, v);
  if (parent) parent.appendChild(node);
  return node;
}

function fmt(x, digits = 2) { return x === null || x === undefined ? "-" : x.toFixed(digits); }

// --- the map: north up, east right --------------------------------------------------------

function fitView(points) {
  if (!points.length) return;
  let nMin = Infinity, nMax = -Infinity, eMin = Infinity, eMax = -Infinity;
  for (const [n, e] of points) {
    nMin = Math.min(nMin, n); nMax = Math.max(nMax, n); eMin = Math.min(eMin, e); eMax = Math.max(eMax, e);
  }
  const need = Math.max(10, (nMax - nMin) / 2 + 6, (eMax - eMin) / 2 + 6);
  // grow at once, shrink slowly: the picture does not breathe with every frame
  view.half = need > view.half ? need : view.half + (need - view.half) * 0.05;
  view.n += ((nMin + nMax) / 2 - view.n) * 0.3;
  view.e += ((eMin + eMax) / 2 - view.e) * 0.3;
}

function xy(p) {  // metres NED -> map pixels (600 x 600)
  const s = 300 / view.half;
  return [300 + (p[1] - view.e) * s, 300 - (p[0] - view.n) * s];
}

function drawGrid(map) {
  const s = 300 / view.half;
  const step = Math.pow(10, Math.floor(Math.log10(view.half)));
  for (let v = Math.ceil((view.e - view.half) / step) * step; v < view.e + view.half; v += step) {
    const x = 300 + (v - view.e) * s;
    el("line", {x1: x, y1: 0, x2: x, y2: 600, class: "grid"}, map);
  }
  for (let v = Math.ceil((view.n - view.half) / step) * step; v < view.n + view.half; v += step) {
    const y = 300 - (v - view.n) * s;
    el("line", {x1: 0, y1: y, x2: 600, y2: y, class: "grid"}, map);
  }
  el("text", {x: 6, y: 14, class: "axis"}, map).textContent = `grid ${step} m, north up`;
}

function drawMap(frame) {
  const map = document.getElementById("map");
  map.replaceChildren();
  const placed = frame.uavs.filter(u => u.pos);
  const pts = placed.map(u => u.pos).concat(placed.filter(u => u.slot).map(u => u.slot));
  for (const t of frame.intruders || []) pts.push(t.pos);
  fitView(pts);
  drawGrid(map);
  const byId = Object.fromEntries(placed.map(u => [u.id, u]));
  for (const edge of frame.edges || []) {
    const a = byId[edge.a], b = byId[edge.b];
    if (!a || !b) continue;
    const [x1, y1] = xy(a.pos), [x2, y2] = xy(b.pos);
    el("line", {x1, y1, x2, y2, class: `edge ${edge.state}`, "data-a": edge.a, "data-b": edge.b}, map);
  }
  const s = 300 / view.half;
  for (const t of frame.intruders || []) {
    if (t.track && t.track.length > 1)
      el("polyline", {points: t.track.map(p => xy(p).join(",")).join(" "), class: "track"}, map);
    const [x, y] = xy(t.pos);
    el("circle", {cx: x, cy: y, r: Math.max(3, t.radius * s), class: "intruder", "data-name": t.name}, map);
    el("text", {x: x + 6, y: y - 6, class: "axis"}, map).textContent = t.name;
  }
  for (const u of placed) {
    if (u.slot) {
      const [gx, gy] = xy(u.slot);
      el("circle", {cx: gx, cy: gy, r: 6, class: "ghost", "data-id": u.id}, map);
    }
    const [x, y] = xy(u.pos);
    const g = el("g", {class: "uav" + (u.mode === "avoid" ? " avoid" : "") + (u.shielded ? " shielded" : "")
                       + (u.present === false ? " absent" : ""),
                       "data-id": u.id, "data-n": u.pos[0], "data-e": u.pos[1], "data-mode": u.mode}, map);
    if (u.mode === "avoid" && frame.avoid_radius_m)
      el("circle", {cx: x, cy: y, r: frame.avoid_radius_m * s, class: "avoid-ring"}, g);
    if (u.cmd_vel) {
      const [cx, cy] = xy([u.pos[0] + u.cmd_vel[0] * VEL_AHEAD_S, u.pos[1] + u.cmd_vel[1] * VEL_AHEAD_S]);
      el("line", {x1: x, y1: y, x2: cx, y2: cy, class: "cmd"}, g);
    }
    if (u.vel) {
      const [vx, vy] = xy([u.pos[0] + u.vel[0] * VEL_AHEAD_S, u.pos[1] + u.vel[1] * VEL_AHEAD_S]);
      el("line", {x1: x, y1: y, x2: vx, y2: vy, class: "vel"}, g);
    }
    el("circle", {cx: x, cy: y, r: 7, class: "body"}, g);
    if (u.shielded) el("circle", {cx: x, cy: y, r: 11, class: "shield-ring"}, g);
    el("text", {x: x + 9, y: y + 4}, g).textContent = `${u.id} ${u.mode}${u.shielded ? " +shield" : ""}`;
  }
  drawAltitudes(frame.uavs);
}

function drawAltitudes(uavs) {
  const strip = document.getElementById("alt");
  strip.replaceChildren();
  const alts = uavs.filter(u => u.alt !== null && u.alt !== undefined);
  const top = Math.max(10, ...alts.map(u => u.alt + 2));
  el("text", {x: 2, y: 12, class: "axis"}, strip).textContent = `${top.toFixed(0)} m`;
  el("line", {x1: 0, y1: 590, x2: 60, y2: 590, class: "grid"}, strip);
  alts.forEach((u, k) => {
    const y = 590 - (u.alt / top) * 570;
    const x = 10 + (k % 4) * 13;
    el("circle", {cx: x, cy: y, r: 5, class: "alt-mark", fill: u.mode === "avoid" ? "#c2185b" : "#1f5fbf",
                  "data-id": u.id, "data-alt": u.alt}, strip);
    el("text", {x: x + 6, y: y + 4, class: "axis"}, strip).textContent = u.id;
  });
}

// --- time plots ---------------------------------------------------------------------------

function drawPlot(id, column, nowId, cursorT) {
  const svg = document.getElementById(id);
  svg.replaceChildren();
  if (!history.length) return;
  const tEnd = history[history.length - 1][0];
  // the window grows with the flight up to HISTORY_S; a replay shows all of it
  const tStart = cursorT === undefined ? Math.max(history[0][0], tEnd - HISTORY_S) : history[0][0];
  const rows = history.filter(r => r[0] >= tStart && r[column] !== null);
  const top = Math.max(1e-3, ...rows.map(r => r[column])) * 1.1;
  const span = Math.max(1e-3, tEnd - tStart);
  const line = el("polyline", {"data-count": rows.length, "data-top": top.toFixed(3),
    points: rows.map(r => `${((r[0] - tStart) / span * 400).toFixed(1)},${(110 - r[column] / top * 105).toFixed(1)}`).join(" ")}, svg);
  line.id = id + "-line";
  if (cursorT !== undefined) {
    const x = (cursorT - tStart) / span * 400;
    el("line", {x1: x, y1: 0, x2: x, y2: 110, class: "cursor"}, svg);
  }
  const now = rows.length ? rows[rows.length - 1][column] : null;
  document.getElementById(nowId).textContent = `now ${fmt(now)}, top ${fmt(top, 1)}`;
}

function drawPlots(cursorT) {
  drawPlot("plot-fe", 1, "fe-now", cursorT);
  drawPlot("plot-c", 2, "c-now", cursorT);
  drawPlot("plot-sep", 3, "sep-now", cursorT);
}

// --- settings, events, summary ------------------------------------------------------------

function drawSettings(settings) {
  const table = document.getElementById("settings");
  table.replaceChildren();
  for (const [kind, body] of Object.entries(settings || {})) {
    const row = table.insertRow();
    row.dataset.kind = kind;
    row.insertCell().textContent = kind;
    const parts = Object.entries(body).filter(([k]) => k !== "revision" && k !== "sender")
      .map(([k, v]) => `${k}=${typeof v === "number" ? +v.toFixed(4) : JSON.stringify(v)}`);
    row.insertCell().textContent = parts.join(", ");
  }
}

function addEvents(events) {
  const list = document.getElementById("events");
  for (const e of events || []) {
    const item = document.createElement("li");
    item.textContent = `${new Date(e.t * 1000).toLocaleTimeString()} ${e.text}`;
    list.prepend(item);
  }
  while (list.children.length > 200) list.lastChild.remove();
}

function drawSummary(frame) {
  const f = frame.figures;
  document.getElementById("summary").textContent =
    `${f.reporting} reporting` + (f.armed === undefined ? "" : `, ${f.armed} armed, ${f.avoiding} avoiding`) +
    `; formation error ${fmt(f.formation_error_m)} m, C ${fmt(f.aggregation_m)} m, ` +
    `min separation ${fmt(f.min_separation_m)} m`;
}

// --- live ----------------------------------------------------------------------------------

function live() {
  const state = document.getElementById("link-state");
  const source = new EventSource("/api/frames");  // reconnects by itself
  source.onopen = () => { state.textContent = "live"; state.className = "on"; };
  source.onerror = () => { state.textContent = "reconnecting"; state.className = "off"; };
  source.onmessage = (message) => {
    const data = JSON.parse(message.data);
    if (data.type === "snapshot") {
      history.length = 0;
      history.push(...data.history);
      document.getElementById("events").replaceChildren();
      addEvents(data.events);
      document.getElementById("swarm-name").textContent = data.swarm;
      return;
    }
    history.push(data.point);
    while (history.length && history[0][0] < data.t - HISTORY_S) history.shift();
    drawMap(data);
    drawPlots();
    drawSettings(data.settings);
    addEvents(data.events);
    drawSummary(data);
    document.body.dataset.frames = +(document.body.dataset.frames || 0) + 1;
  };
}

async function command(body) {
  const reply = document.getElementById("reply");
  reply.textContent = `${body.action}: sending...`;
  delete reply.dataset.ok;  // set again by this command's answer
  const headers = {"Content-Type": "application/json"};
  if (token) headers["X-Swarm-Token"] = token;
  try {
    const resp = await fetch("/api/command", {method: "POST", headers, body: JSON.stringify(body)});
    const answer = await resp.json();
    reply.textContent = answer.lines.join("\n");
    reply.dataset.ok = answer.ok;
  } catch (err) {
    reply.textContent = `${body.action}: ${err}`;
  }
}

function setUpButtons(info) {
  if (!info.controls) {
    document.getElementById("buttons").hidden = true;
    const off = document.getElementById("controls-off");
    off.hidden = false;
    off.textContent = info.mode === "replay" ? "a replay takes no commands"
      : "commands are off: this view listens beyond loopback without --token";
    return;
  }
  for (const button of document.querySelectorAll("#buttons button")) {
    button.onclick = () => {
      const action = button.dataset.action;
      if (action === "formation")
        command({action, shape: document.getElementById("shape").value,
                 spacing_m: +document.getElementById("spacing").value});
      else if (action === "takeoff") command({action, alt_m: info.takeoff_alt_m});
      else command({action});
    };
  }
}

// --- replay --------------------------------------------------------------------------------

async function replay() {
  const doc = await (await fetch("/api/replay")).json();
  document.getElementById("swarm-name").textContent = `replay of ${doc.recording}`;
  const state = document.getElementById("link-state");
  state.textContent = "replay"; state.className = "on";
  history.push(...doc.history);
  const bar = document.getElementById("replay-bar");
  const slider = document.getElementById("slider");
  bar.hidden = false;
  slider.max = doc.frames.length - 1;
  const show = (k) => {
    const frame = doc.frames[k];
    drawMap(frame);
    drawPlots(frame.t);
    drawSummary(frame);
    document.getElementById("replay-time").textContent = `${frame.t.toFixed(1)} s`;
  };
  slider.oninput = () => show(+slider.value);
  let timer = null;
  document.getElementById("play").onclick = () => {
    if (timer) { clearInterval(timer); timer = null; return; }
    timer = setInterval(() => {
      if (+slider.value >= doc.frames.length - 1) { clearInterval(timer); timer = null; return; }
      slider.value = +slider.value + 1;
      show(+slider.value);
    }, 200);
  };
  show(0);
}

(async () => {
  const info = await (await fetch("/api/info")).json();
  setUpButtons(info);
  if (info.mode === "replay") replay(); else live();
})();
