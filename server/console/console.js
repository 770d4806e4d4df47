// The console page: maps (uploaded here, listed in localStorage since the API has no map list and no
// route that returns cells), a robot pose whose scan the page casts, a goal, Localize / Plan, and a
// replanning session driven by a simulated robot. `?demo=1` loads demo.json and runs by itself.

import { ApiError, call, setToken } from "./api.js";
import { alongPath, castScan, clearMove, compose, relative, wrap } from "./geometry.js";
import { COLORS, densityColor, mapImage, modeColor, render, View } from "./draw.js";
import { cellsToGridData, decodeCells, encodeCells, fromJson, fromMapServer, parseMapYaml } from "./mapfiles.js";

const STORE_KEY = "diffnav.console.maps";
const $ = (id) => document.getElementById(id);

const state = {
  maps: [], // {map_id, name, width, height, resolution, origin: {x, y}, cells: Uint8Array}
  map: null,
  mapImage: null,
  models: [],
  numRays: 64,
  tool: "pose",
  pose: null, // the robot's true pose (what the page casts scans from)
  goal: null,
  scan: null,
  scanPose: null,
  localize: null, // last localize answer (+ client round trip)
  plan: null, // last plan answer
  session: null, // {id, path, start, trail, seq, answer, playing}
  robotRadius: 0,
  timings: {}, // page-side milestones (performance.now() ms), e.g. demo_drawn
};
const view = new View();
const canvas = $("canvas");
const ctx = canvas.getContext("2d");

// --- drawing ---------------------------------------------------------------------------------

let frame = 0;
function redraw() {
  if (!frame) frame = requestAnimationFrame(paint);
}

function paint() {
  frame = 0;
  const dpr = window.devicePixelRatio || 1;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  view.width = w;
  view.height = h;
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  render(ctx, view, state);
  for (const resolve of paintWaiters.splice(0)) resolve();
}

const paintWaiters = [];
/** Resolves after the next paint (the demo's timing mark is taken there). */
function painted() {
  return new Promise((resolve) => {
    paintWaiters.push(resolve);
    redraw();
  });
}

new ResizeObserver(redraw).observe(canvas);

// --- errors ----------------------------------------------------------------------------------

/** Show a failure on the page: what was being done, the HTTP status and the contract's error body. */
function showError(what, err) {
  const box = document.createElement("div");
  box.className = "error";
  const head = document.createElement("div");
  head.className = "what";
  const detail = document.createElement("div");
  if (err instanceof ApiError) {
    head.textContent = `${what} failed` + (err.status ? ` (HTTP ${err.status})` : "");
    const code = document.createElement("code");
    code.textContent = err.code;
    detail.append(code, `: ${err.message}`);
    if (err.retryAfter) detail.append(` (retry after ${err.retryAfter} s)`);
  } else {
    head.textContent = `${what} failed`;
    detail.textContent = err && err.message ? err.message : String(err);
  }
  const close = document.createElement("button");
  close.textContent = "\u00d7";
  close.title = "dismiss";
  close.onclick = () => box.remove();
  box.append(head, detail, close);
  const errors = $("errors");
  errors.append(box);
  while (errors.children.length > 4) errors.firstChild.remove();
  return box;
}

/** Run an action with the busy marker; failures go to showError. */
async function action(what, fn) {
  $("busy").hidden = false;
  try {
    return await fn();
  } catch (err) {
    showError(what, err);
    return undefined;
  } finally {
    $("busy").hidden = true;
    updateControls();
  }
}

// --- maps ------------------------------------------------------------------------------------

function saveMaps() {
  const rows = state.maps.map((m) => ({ ...m, cells: encodeCells(m.cells) }));
  try {
    localStorage.setItem(STORE_KEY, JSON.stringify(rows));
  } catch (e) {
    showError("Keeping the map list in this browser", new Error(`${e.message}: the list lasts until reload`));
  }
}

function loadStoredMaps() {
  let rows = [];
  try {
    rows = JSON.parse(localStorage.getItem(STORE_KEY) || "[]");
  } catch {
    rows = [];
  }
  for (const r of rows) {
    try {
      state.maps.push({ ...r, cells: decodeCells(r.cells, r.width * r.height) });
    } catch (e) {
      showError(`Reading the stored map ${r.name}`, e);
    }
  }
}

/** Post a map (either wire form), add it to the list with the cells decoded here, select it. */
async function postMap(name, decoded) {
  const info = await call("POST", "/v1/maps", decoded.body);
  if (info.width !== decoded.width || info.height !== decoded.height) {
    throw new Error(`the server read ${info.width}x${info.height} cells, the page ${decoded.width}x${decoded.height}`);
  }
  const entry = {
    map_id: info.map_id,
    name,
    width: info.width,
    height: info.height,
    resolution: info.resolution,
    origin: { x: info.origin.x, y: info.origin.y },
    cells: decoded.cells,
  };
  state.maps = state.maps.filter((m) => m.map_id !== entry.map_id);
  state.maps.unshift(entry);
  saveMaps();
  selectMap(entry.map_id, true);
  return entry;
}

/** Post a listed map again from the page's copy of its cells (the server lost or deleted it). */
async function repostMap(entry) {
  const body = {
    width: entry.width,
    height: entry.height,
    resolution: entry.resolution,
    origin: { x: entry.origin.x, y: entry.origin.y, theta: 0 },
    data: cellsToGridData(entry.cells),
  };
  const info = await call("POST", "/v1/maps", body);
  entry.map_id = info.map_id;
  saveMaps();
}

/** Check the listed maps against the server (GET /v1/maps/{id}); post the missing ones again. */
async function syncMaps() {
  for (const entry of state.maps) {
    try {
      await call("GET", `/v1/maps/${encodeURIComponent(entry.map_id)}`);
    } catch (err) {
      if (!(err instanceof ApiError) || err.status !== 404) throw err;
      await repostMap(entry);
    }
  }
  renderMapList();
}

function renderMapList() {
  const sel = $("map-select");
  sel.replaceChildren(
    ...state.maps.map((m) => {
      const o = document.createElement("option");
      o.value = m.map_id;
      o.textContent = `${m.name}  (${m.width}\u00d7${m.height})`;
      o.selected = state.map && state.map.map_id === m.map_id;
      return o;
    }),
  );
  const m = state.map;
  $("map-info").innerHTML = m
    ? `<b>${m.width}\u00d7${m.height}</b> cells of <b>${m.resolution}</b> m, ` +
      `${(m.width * m.resolution).toFixed(2)} \u00d7 ${(m.height * m.resolution).toFixed(2)} m, ` +
      `origin (${m.origin.x}, ${m.origin.y})<br>id <code>${m.map_id.slice(0, 16)}\u2026</code>`
    : "no map: upload one or open <a href='?demo=1'>the demo</a>";
}

function selectMap(mapId, fit) {
  const m = state.maps.find((e) => e.map_id === mapId) || null;
  if (m !== state.map) {
    closeSessionQuietly();
    state.map = m;
    state.mapImage = m ? mapImage(m) : null;
    state.pose = state.goal = state.scan = state.scanPose = null;
    state.localize = state.plan = null;
  }
  if (m && fit) {
    view.width = canvas.clientWidth;
    view.height = canvas.clientHeight;
    view.fit(m);
  }
  renderMapList();
  renderPanels();
  redraw();
}

function uploadFields() {
  return {
    resolution: Number($("up-resolution").value),
    origin: [Number($("up-origin-x").value), Number($("up-origin-y").value), 0],
    negate: Number($("up-negate").value),
    occupied_thresh: Number($("up-occ").value),
    free_thresh: Number($("up-free").value),
  };
}

/** A chosen YAML fills the fields (the user may still edit them before Upload). */
async function onFilesChosen() {
  const files = [...$("map-files").files];
  const yaml = files.find((f) => /\.ya?ml$/i.test(f.name));
  if (!yaml) return;
  const f = parseMapYaml(await yaml.text());
  if (f.resolution !== undefined) $("up-resolution").value = f.resolution;
  if (Array.isArray(f.origin)) {
    $("up-origin-x").value = f.origin[0];
    $("up-origin-y").value = f.origin[1];
  }
  if (f.negate !== undefined) $("up-negate").value = String(f.negate ? 1 : 0);
  if (f.occupied_thresh !== undefined) $("up-occ").value = f.occupied_thresh;
  if (f.free_thresh !== undefined) $("up-free").value = f.free_thresh;
}

async function uploadMap() {
  const files = [...$("map-files").files];
  const json = files.find((f) => /\.json$/i.test(f.name));
  const image = files.find((f) => /\.(pgm|png)$/i.test(f.name));
  if (json) {
    const obj = JSON.parse(await json.text());
    if (obj.map) return loadScene(obj, json.name.replace(/\.json$/i, "")); // a scene file like demo.json
    return postMap(json.name.replace(/\.json$/i, ""), await fromJson(obj));
  }
  if (!image) throw new Error("choose a PGM/PNG image (with its YAML) or an OccupancyGrid JSON file");
  const bytes = new Uint8Array(await image.arrayBuffer());
  return postMap(image.name.replace(/\.(pgm|png)$/i, ""), await fromMapServer(bytes, uploadFields()));
}

// --- robot, scan -----------------------------------------------------------------------------

function setPose(p) {
  state.pose = p;
  state.localize = state.plan = null;
  closeSessionQuietly();
  recast();
}

/** Cast the scan the robot at its true pose sees (the contract's LIDAR rules), and show it. */
function recast() {
  if (!state.map || !state.pose) return;
  state.scan = castScan(state.map, state.pose, state.numRays, Math.max(0, Number($("scan-noise").value) || 0));
  state.scanPose = { ...state.pose };
  renderPanels();
  redraw();
}

// --- localize and plan -----------------------------------------------------------------------

function requestBase(kind) {
  const body = { map_id: state.map.map_id, scan: state.scan };
  const pre = kind === "localize" ? "loc" : "plan";
  body.num_samples = Number($(`${pre}-samples`).value);
  body.steps = Number($(`${pre}-steps`).value);
  const model = $(`${pre}-model`).value;
  if (model) body.model = model;
  const seed = $("seed").value;
  if (seed !== "") body.seed = Number(seed);
  const selection = $("selection").value;
  if (selection) body.selection = selection;
  if (kind !== "localize") {
    body.goal = state.goal;
    if (state.robotRadius > 0) body.robot_radius = state.robotRadius;
  }
  return body;
}

function needScene(goal) {
  if (!state.map) throw new Error("no map selected: upload one or open the demo (?demo=1)");
  if (!state.pose) throw new Error("no robot pose: pick the Pose tool and click on the map (drag for the heading)");
  if (goal && !state.goal) throw new Error("no goal: pick the Goal tool and click on the map (drag for the heading)");
}

async function timed(method, path, body) {
  const t0 = performance.now();
  const answer = await call(method, path, body);
  answer.round_trip_ms = performance.now() - t0;
  return answer;
}

async function localize() {
  needScene(false);
  state.localize = await timed("POST", "/v1/localize", { ...requestBase("localize"), return_samples: true });
  renderPanels();
  redraw();
}

async function plan() {
  needScene(true);
  closeSessionQuietly();
  state.plan = await timed("POST", "/v1/plan", { ...requestBase("plan"), return_candidates: true });
  renderPanels();
  redraw();
}

// --- session with a simulated robot ----------------------------------------------------------

async function openSession() {
  needScene(true);
  await closeSession();
  const answer = await timed("POST", "/v1/sessions", requestBase("session"));
  state.localize = state.plan = null;
  state.session = { id: answer.session_id, answer, path: answer.path, start: answer.start, modes: answer.modes,
    trail: [{ ...state.pose }], seq: 0, blocked: false, playing: false };
  renderPanels();
  redraw();
}

/** Drive the true robot a step along the answered path (the motion the estimate says takes it
 * there), then replan with that odometry and the scan cast where the robot really is. */
async function stepSession() {
  const s = state.session;
  if (!s) throw new Error("no session: press Open first");
  const stepM = Math.max(0.001, Number($("sess-step").value) || 0.1);
  const target = alongPath(s.path, stepM);
  const motion = relative(s.start, target); // in the estimate's frame = the robot's frame
  const moved = clearMove(state.map, state.pose, compose(state.pose, motion));
  const odometry = relative(state.pose, moved);
  state.pose = { x: moved.x, y: moved.y, theta: wrap(moved.theta) };
  s.blocked = moved.blocked;
  s.trail.push({ ...state.pose });
  recast();
  const answer = await timed("POST", `/v1/sessions/${encodeURIComponent(s.id)}/replan`, {
    scan: state.scan,
    odometry,
  });
  if (state.session !== s) return; // closed meanwhile
  Object.assign(s, { answer, path: answer.path, start: answer.start, modes: answer.modes, seq: answer.seq });
  renderPanels();
  redraw();
}

async function playSession() {
  const s = state.session;
  if (!s) throw new Error("no session: press Open first");
  if (s.playing) {
    s.playing = false;
    return;
  }
  s.playing = true;
  updateControls();
  try {
    while (s.playing && state.session === s && !s.answer.arrived && !s.blocked) {
      await stepSession();
      await new Promise((r) => setTimeout(r, Math.max(0, Number($("sess-interval").value) || 0)));
    }
  } finally {
    s.playing = false;
  }
}

async function closeSession() {
  const s = state.session;
  if (!s) return;
  s.playing = false;
  state.session = null;
  renderPanels();
  redraw();
  await call("DELETE", `/v1/sessions/${encodeURIComponent(s.id)}`);
}

/** Close a session the user is moving away from (new pose, new map); a failure still shows. */
function closeSessionQuietly() {
  if (state.session) action("Closing the session", closeSession);
}

// --- panels ----------------------------------------------------------------------------------

const f3 = (v) => (typeof v === "number" ? v.toFixed(3) : "\u2013");
const poseText = (p) => (p ? `(${f3(p.x)}, ${f3(p.y)}, ${f3(p.theta)})` : "\u2013");

function timingRows(t, roundTrip) {
  const rows = Object.entries(t || {}).map(([k, v]) => `<tr><td>${k}</td><td class="num">${v.toFixed(1)} ms</td></tr>`);
  if (roundTrip !== undefined) rows.push(`<tr><td>round trip (page)</td><td class="num">${roundTrip.toFixed(1)} ms</td></tr>`);
  return rows.join("");
}

function modeRows(modes) {
  if (!modes || !modes.length) return "";
  const shown = modes.filter((m, i) => i === 0 || m.weight >= 0.001);
  const rest = modes.length - shown.length;
  return shown
    .map((m, i) => `<tr><td><span class="swatch" style="background:${modeColor(i)}"></span>${i + 1}</td>` +
      `<td>${poseText(m)}</td><td class="num">${(100 * m.weight).toFixed(1)}%</td></tr>`)
    .join("") + (rest ? `<tr><td></td><td colspan="2">${rest} more below 0.1%</td></tr>` : "");
}

function answerBlock(title, a, lines) {
  const flags = [];
  if (a.confidence !== undefined) flags.push(`confidence <b>${(100 * a.confidence).toFixed(1)}%</b>`);
  if (a.collision_free !== undefined) flags.push(a.collision_free ? "collision-free" : "<b>collides</b>");
  if (a.degraded) flags.push(`degraded to ${a.degraded.num_samples}\u00d7${a.degraded.steps}`);
  const modes = modeRows(a.modes);
  return `<div class="block"><div><b>${title}</b> ${a.model || ""}</div>` +
    [...lines, flags.join(" \u00b7 ")].filter(Boolean).map((l) => `<div>${l}</div>`).join("") +
    (modes ? `<div class="sub-h">pose modes</div><table>${modes}</table>` : "") +
    `<div class="sub-h">timing</div><table>${timingRows(a.timing_ms, a.round_trip_ms)}</table></div>`;
}

function renderPanels() {
  const scanHits = state.scan ? state.scan.ranges.filter((r) => r !== null).length : 0;
  $("robot-info").innerHTML =
    `robot <b>${poseText(state.pose)}</b><br>goal <b>${poseText(state.goal)}</b>` +
    (state.scan ? `<br>scan: ${state.scan.ranges.length} rays, ${scanHits} hits` : "");
  const parts = [];
  if (state.localize) {
    const l = state.localize;
    const err = state.scanPose ? Math.hypot(l.pose.x - state.scanPose.x, l.pose.y - state.scanPose.y) : null;
    parts.push(answerBlock("Localize", l, [
      `pose <b>${poseText(l.pose)}</b>`,
      (err === null ? "" : `${err.toFixed(3)} m from the robot`) + (l.samples ? `, ${l.samples.length} samples` : ""),
    ]));
  }
  if (state.plan) {
    const p = state.plan;
    parts.push(answerBlock("Plan", p, [
      `start <b>${poseText(p.start)}</b>`,
      `${p.path.length} poses` + (p.candidates ? `, ${p.candidates.length} candidates` : ""),
    ]));
  }
  $("results").innerHTML = parts.join("") || "press Localize or Plan";
  const s = state.session;
  if (!s) {
    $("session-info").innerHTML = "no session";
  } else {
    const a = s.answer, flags = [];
    if (a.arrived !== undefined) flags.push(a.arrived ? "<b>arrived</b>" : "driving");
    if (a.distance_to_goal !== undefined) flags.push(`${a.distance_to_goal.toFixed(2)} m to go`);
    if (a.relocalized) flags.push("<b>relocalized</b>");
    if (a.warm_start !== undefined) flags.push(a.warm_start ? "warm start" : "full plan");
    if (s.blocked) flags.push("<b>robot blocked by a wall</b>");
    const err = Math.hypot(s.start.x - state.pose.x, s.start.y - state.pose.y);
    $("session-info").innerHTML = answerBlock(`Session <code>${s.id.slice(0, 8)}</code>`, a, [
      `replan #<b>${s.seq}</b> \u00b7 ${flags.join(" \u00b7 ")}`,
      `estimate <b>${poseText(s.start)}</b>`,
      `${err.toFixed(3)} m from the true pose`,
    ]);
  }
  renderLegend();
  updateControls();
}

function renderLegend() {
  const items = [];
  const add = (color, text, style = "") => items.push(`<span><i style="background:${color};${style}"></i>${text}</span>`);
  if (state.pose) add(COLORS.robot, state.session ? "robot (true pose)" : "robot (clicked)", "height:8px;border-radius:50%");
  if (state.scan) add(COLORS.hit, "scan");
  if (state.goal) add(COLORS.goal, "goal", "height:8px;border-radius:50%");
  if (state.localize && state.localize.samples) {
    add(`linear-gradient(90deg, ${densityColor(0)}, ${densityColor(0.5)}, ${densityColor(1)})`, "samples, low \u2192 high density", "width:40px;height:6px");
  }
  if ((state.session && state.session.modes) || (state.plan || state.localize || {}).modes) add(modeColor(0), "pose modes (weight)", "height:2px");
  if (state.localize || state.plan || state.session) add(COLORS.estimate, "estimate", "height:8px;border-radius:50%");
  if (state.plan || state.session) add(COLORS.path, "path");
  if (state.plan && state.plan.candidates) add("rgba(0, 184, 74, 0.35)", "candidates", "height:1px");
  $("legend").innerHTML = items.join("");
}

function updateControls() {
  const hasScene = !!(state.map && state.pose), s = state.session;
  $("do-localize").disabled = !hasScene;
  $("do-plan").disabled = !(hasScene && state.goal);
  $("sess-open").disabled = !(hasScene && state.goal);
  $("sess-step-btn").disabled = !s || s.playing;
  $("sess-play").disabled = !s;
  $("sess-play").textContent = s && s.playing ? "Pause" : "Play";
  $("sess-close").disabled = !s;
  $("map-forget").disabled = $("map-delete").disabled = $("map-fit").disabled = !state.map;
  for (const b of document.querySelectorAll(".tool")) b.classList.toggle("active", b.dataset.tool === state.tool);
}

// --- pointer: place poses (drag for heading), pan, zoom ----------------------------------------

let drag = null;
canvas.addEventListener("contextmenu", (e) => e.preventDefault());
canvas.addEventListener("pointerdown", (e) => {
  canvas.setPointerCapture(e.pointerId);
  const pan = e.button !== 0 || state.tool === "pan" || !state.map;
  const [wx, wy] = view.toWorld(e.offsetX, e.offsetY);
  drag = { pan, sx: e.offsetX, sy: e.offsetY, wx, wy, cx: view.cx, cy: view.cy };
  if (pan) canvas.classList.add("panning");
});
canvas.addEventListener("pointermove", (e) => {
  const [wx, wy] = view.toWorld(e.offsetX, e.offsetY);
  $("cursor").textContent = `x ${wx.toFixed(3)}  y ${wy.toFixed(3)} m`;
  if (!drag) return;
  if (drag.pan) {
    view.cx = drag.cx - (e.offsetX - drag.sx) / view.scale;
    view.cy = drag.cy + (e.offsetY - drag.sy) / view.scale;
    redraw();
  } else if (Math.hypot(e.offsetX - drag.sx, e.offsetY - drag.sy) > 4) {
    place(drag.wx, drag.wy, Math.atan2(wy - drag.wy, wx - drag.wx));
  }
});
canvas.addEventListener("pointerup", (e) => {
  if (drag && !drag.pan) {
    const [wx, wy] = view.toWorld(e.offsetX, e.offsetY);
    const moved = Math.hypot(e.offsetX - drag.sx, e.offsetY - drag.sy) > 4;
    const previous = state.tool === "goal" ? state.goal : state.pose;
    place(drag.wx, drag.wy, moved ? Math.atan2(wy - drag.wy, wx - drag.wx) : previous ? previous.theta : 0);
  }
  drag = null;
  canvas.classList.remove("panning");
});
canvas.addEventListener("wheel", (e) => {
  e.preventDefault();
  view.zoomAt(e.offsetX, e.offsetY, Math.exp(-e.deltaY * 0.0015));
  redraw();
}, { passive: false });

function place(x, y, theta) {
  const p = { x, y, theta: wrap(theta) };
  if (state.tool === "goal") {
    state.goal = p;
    state.plan = null;
    closeSessionQuietly();
    renderPanels();
    redraw();
  } else {
    setPose(p);
  }
}

function setTool(tool) {
  state.tool = tool;
  updateControls();
}

document.addEventListener("keydown", (e) => {
  if (e.target.closest("input, select, textarea")) return;
  const tools = { p: "pose", g: "goal", h: "pan" };
  if (tools[e.key]) setTool(tools[e.key]);
  if (e.key === "f" && state.map) selectMap(state.map.map_id, true);
});

// --- controls --------------------------------------------------------------------------------

for (const b of document.querySelectorAll(".tool")) b.onclick = () => setTool(b.dataset.tool);
$("map-select").onchange = (e) => selectMap(e.target.value, true);
$("map-fit").onclick = () => state.map && selectMap(state.map.map_id, true);
$("map-forget").onclick = () => {
  state.maps = state.maps.filter((m) => m !== state.map);
  saveMaps();
  selectMap(state.maps.length ? state.maps[0].map_id : null, true);
};
$("map-delete").onclick = () => action("Deleting the map", async () => {
  const m = state.map;
  await call("DELETE", `/v1/maps/${encodeURIComponent(m.map_id)}`);
  state.maps = state.maps.filter((e) => e !== m);
  saveMaps();
  selectMap(state.maps.length ? state.maps[0].map_id : null, true);
});
$("map-files").onchange = () => action("Reading the map YAML", onFilesChosen);
$("map-upload").onclick = () => action("Uploading the map", uploadMap);
$("do-localize").onclick = () => action("Localize", localize);
$("do-plan").onclick = () => action("Plan", plan);
$("do-clear").onclick = () => {
  state.localize = state.plan = null;
  renderPanels();
  redraw();
};
$("sess-open").onclick = () => action("Opening the session", openSession);
$("sess-step-btn").onclick = () => action("Replan", stepSession);
$("sess-play").onclick = () => action("Replan", playSession);
$("sess-close").onclick = () => action("Closing the session", closeSession);
$("scan-noise").onchange = () => recast();
$("robot-radius").onchange = () => {
  state.robotRadius = Math.max(0, Number($("robot-radius").value) || 0);
  redraw();
};
$("token").value = sessionStorage.getItem("diffnav.console.token") || "";
setToken($("token").value);
$("token").onchange = () => {
  sessionStorage.setItem("diffnav.console.token", $("token").value);
  setToken($("token").value);
  action("Connecting", connect);
};

// --- start -----------------------------------------------------------------------------------

async function connect() {
  const status = $("server-status");
  try {
    const { models } = await call("GET", "/v1/models");
    state.models = models;
    const joint = models.find((m) => m.kind === "joint" && m.default) || models.find((m) => m.kind === "joint");
    state.numRays = (joint || models[0] || { num_rays: 64 }).num_rays;
    for (const id of ["loc-model", "plan-model"]) {
      const opts = [new Option("server default", ""), ...models.map((m) => new Option(`${m.name}@${m.version}`, `${m.name}@${m.version}`))];
      $(id).replaceChildren(...opts);
    }
    status.textContent = models.map((m) => `${m.name}@${m.version}${m.default ? " (default)" : ""}`).join(" \u00b7 ");
    status.className = "status ok";
  } catch (err) {
    status.textContent = "server not ready";
    status.className = "status bad";
    throw err;
  }
}

/** Connect, waiting out a server that is still loading its models (503 with Retry-After). */
async function connectWhenReady() {
  let shown = null;
  for (let attempt = 0; ; attempt++) {
    try {
      await connect();
      if (shown) shown.remove();
      return;
    } catch (err) {
      const loading = err instanceof ApiError && err.status === 503;
      if (attempt === 0 || !loading) shown = showError("Connecting to the server", err);
      if (!loading) return;
      $("server-status").textContent = "server loading its models, retrying\u2026";
      await new Promise((r) => setTimeout(r, 1000 * Math.min(Number(err.retryAfter) || 1, 5)));
    }
  }
}

/** A scene file ({map, pose, goal}, like demo.json): post its map, place the robot and goal. */
async function loadScene(scene, name) {
  await postMap(name, await fromJson(scene.map));
  if (scene.goal) state.goal = scene.goal;
  if (scene.pose) setPose(scene.pose);
}

/** ?demo=1: the shipped scene, then Localize and Plan at once; timings.demo_drawn marks the paint
 * (performance.now(): ms since navigation start), after connected, demo_map_posted, demo_answered. */
async function demo() {
  const res = await fetch("demo.json");
  if (!res.ok) throw new ApiError(res.status, "not_found", "demo.json is not served");
  const scene = await res.json();
  $("seed").value = "0";
  await loadScene(scene, "demo");
  state.timings.demo_map_posted = performance.now();
  await Promise.all([localize(), plan()]);
  state.timings.demo_answered = performance.now();
  await painted();
  state.timings.demo_drawn = performance.now();
  document.body.dataset.demo = "drawn";
}

async function start() {
  loadStoredMaps();
  renderMapList();
  renderPanels();
  await connectWhenReady();
  state.timings.connected = performance.now();
  await action("Checking the stored maps", syncMaps);
  const params = new URLSearchParams(location.search);
  if (params.get("demo") === "1") await action("Demo", demo);
  else if (state.maps.length) selectMap(state.maps[0].map_id, true);
  document.body.dataset.ready = "1";
}

window.diffnavConsole = { state, view, castScan, redraw };
start();
