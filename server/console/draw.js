// The map view, drawn like RViz on a 2D canvas: the occupancy grid at its own resolution, a metric
// grid and the frame's axes, the scan, poses, samples shaded by density, pose modes and paths.
// World (map frame, meters) -> screen: x right, y up, `view.scale` pixels per meter about view.cx/cy.

import { OCC_HIT, OCC_UNKNOWN } from "./geometry.js";

export const COLORS = {
  background: "#16191f",
  free: "#eef0f3",
  obstacle: "#23262d",
  unknown: "#7b8290",
  grid: "rgba(120, 132, 155, 0.33)",
  gridMajor: "rgba(120, 132, 155, 0.6)",
  label: "#d5dbe6",
  scan: "rgba(255, 64, 64, 0.3)",
  scanMiss: "rgba(255, 64, 64, 0.16)",
  hit: "#ff3030",
  robot: "#0091ea",
  goal: "#d500f9",
  estimate: "#ff6d00",
  path: "#00b84a",
  trail: "#0091ea",
};
const MODE_COLORS = ["#ffab00", "#00bcd4", "#f06292", "#aeea00", "#b388ff", "#ff8a65", "#4dd0e1", "#dce775"];
const VIRIDIS = [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]];

export function modeColor(i) {
  return MODE_COLORS[i % MODE_COLORS.length];
}

/** viridis at u in [0, 1] (samples: dark = low density, yellow = high). */
export function densityColor(u) {
  const f = Math.min(Math.max(u, 0), 1) * (VIRIDIS.length - 1);
  const i = Math.min(Math.floor(f), VIRIDIS.length - 2), t = f - i;
  const c = VIRIDIS[i].map((v, k) => Math.round(v + (VIRIDIS[i + 1][k] - v) * t));
  return `rgb(${c[0]}, ${c[1]}, ${c[2]})`;
}

/** The map's cells as an image, one pixel a cell, top row = largest y (drawn scaled, unsmoothed). */
export function mapImage(map) {
  const canvas = new OffscreenCanvas(map.width, map.height);
  const ctx = canvas.getContext("2d");
  const img = ctx.createImageData(map.width, map.height);
  const rgb = (hex) => [1, 3, 5].map((i) => parseInt(hex.slice(i, i + 2), 16));
  const free = rgb(COLORS.free), hit = rgb(COLORS.obstacle), unknown = rgb(COLORS.unknown);
  for (let r = 0; r < map.height; r++) {
    const dst = (map.height - 1 - r) * map.width;
    for (let c = 0; c < map.width; c++) {
      const v = map.cells[r * map.width + c];
      const color = v === OCC_HIT ? hit : v === OCC_UNKNOWN ? unknown : free;
      img.data.set(color, 4 * (dst + c));
      img.data[4 * (dst + c) + 3] = 255;
    }
  }
  ctx.putImageData(img, 0, 0);
  return canvas;
}

export class View {
  constructor() {
    this.cx = 0;
    this.cy = 0;
    this.scale = 100; // pixels per meter
    this.width = 1;
    this.height = 1;
  }

  toScreen(x, y) {
    return [(x - this.cx) * this.scale + this.width / 2, this.height / 2 - (y - this.cy) * this.scale];
  }

  toWorld(sx, sy) {
    return [(sx - this.width / 2) / this.scale + this.cx, (this.height / 2 - sy) / this.scale + this.cy];
  }

  /** Zoom by `factor` keeping the world point under (sx, sy) fixed. */
  zoomAt(sx, sy, factor) {
    const [wx, wy] = this.toWorld(sx, sy);
    this.scale = Math.min(Math.max(this.scale * factor, 2), 20000);
    const [nx, ny] = this.toWorld(sx, sy);
    this.cx += wx - nx;
    this.cy += wy - ny;
  }

  fit(map) {
    const w = map.width * map.resolution, h = map.height * map.resolution;
    this.cx = map.origin.x + w / 2;
    this.cy = map.origin.y + h / 2;
    this.scale = 0.9 * Math.min(this.width / w, this.height / h);
  }
}

/** Grid spacing (m): 1, 2 or 5 times a power of ten, at least `minPx` pixels apart. */
function gridStep(scale, minPx) {
  const raw = minPx / scale, p = 10 ** Math.floor(Math.log10(raw));
  return [1, 2, 5, 10].map((k) => k * p).find((s) => s >= raw);
}

function fmt(v, step) {
  const digits = Math.max(0, -Math.floor(Math.log10(step) + 1e-9));
  return v.toFixed(digits);
}

/** A grid label, outlined so it reads on the light map and on the dark background alike. */
function gridLabel(ctx, text, x, y) {
  ctx.font = "11px system-ui, sans-serif";
  ctx.lineWidth = 3;
  ctx.strokeStyle = "rgba(22, 25, 31, 0.9)";
  ctx.strokeText(text, x, y);
  ctx.fillStyle = COLORS.label;
  ctx.fillText(text, x, y);
}

function drawGrid(ctx, view) {
  const step = gridStep(view.scale, 70);
  const [x0, y1] = view.toWorld(0, 0), [x1, y0] = view.toWorld(view.width, view.height);
  const labels = [];
  ctx.lineWidth = 1;
  for (let k = Math.ceil(x0 / step); k * step <= x1; k++) {
    const x = k * step, [sx] = view.toScreen(x, 0), major = k % 5 === 0;
    ctx.strokeStyle = major ? COLORS.gridMajor : COLORS.grid;
    ctx.beginPath();
    ctx.moveTo(Math.round(sx) + 0.5, 0);
    ctx.lineTo(Math.round(sx) + 0.5, view.height);
    ctx.stroke();
    labels.push([fmt(x, step), sx + 3, 14]);
  }
  for (let k = Math.ceil(y0 / step); k * step <= y1; k++) {
    const y = k * step, [, sy] = view.toScreen(0, y), major = k % 5 === 0;
    ctx.strokeStyle = major ? COLORS.gridMajor : COLORS.grid;
    ctx.beginPath();
    ctx.moveTo(0, Math.round(sy) + 0.5);
    ctx.lineTo(view.width, Math.round(sy) + 0.5);
    ctx.stroke();
    labels.push([fmt(y, step), 4, sy - 3]);
  }
  for (const [text, x, y] of labels) gridLabel(ctx, text, x, y);
  ctx.lineWidth = 1;
  return step;
}

function drawAxes(ctx, view, length) {
  const [ox, oy] = view.toScreen(0, 0), px = length * view.scale;
  for (const [dx, dy, color, name] of [[1, 0, "#ff3b30", "x"], [0, -1, "#34c759", "y"]]) {
    arrowLine(ctx, ox, oy, ox + dx * px, oy + dy * px, color, 2.5);
    ctx.fillStyle = color;
    ctx.font = "bold 12px system-ui, sans-serif";
    ctx.fillText(name, ox + dx * px + (dx ? 4 : -4), oy + dy * px - (dy ? 4 : -14));
  }
}

function drawScaleBar(ctx, view) {
  const step = gridStep(view.scale, 90), px = step * view.scale;
  const x = view.width - 20 - px, y = view.height - 44;
  ctx.fillStyle = "rgba(18, 21, 26, 0.85)";
  ctx.fillRect(x - 8, y - 16, px + 16, 26);
  ctx.strokeStyle = "#dfe3ea";
  ctx.lineWidth = 2;
  ctx.beginPath();
  ctx.moveTo(x, y - 4);
  ctx.lineTo(x, y + 2);
  ctx.lineTo(x + px, y + 2);
  ctx.lineTo(x + px, y - 4);
  ctx.stroke();
  ctx.fillStyle = "#dfe3ea";
  ctx.font = "11px system-ui, sans-serif";
  ctx.textAlign = "center";
  ctx.fillText(`${fmt(step, step)} m`, x + px / 2, y - 4);
  ctx.textAlign = "left";
}

function arrowLine(ctx, x0, y0, x1, y1, color, width) {
  const a = Math.atan2(y1 - y0, x1 - x0), head = 4 + 2 * width;
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = width;
  ctx.beginPath();
  ctx.moveTo(x0, y0);
  ctx.lineTo(x1 - Math.cos(a) * head * 0.6, y1 - Math.sin(a) * head * 0.6);
  ctx.stroke();
  ctx.beginPath();
  ctx.moveTo(x1, y1);
  ctx.lineTo(x1 - head * Math.cos(a - 0.45), y1 - head * Math.sin(a - 0.45));
  ctx.lineTo(x1 - head * Math.cos(a + 0.45), y1 - head * Math.sin(a + 0.45));
  ctx.closePath();
  ctx.fill();
}

/** A pose as a filled arrow `len` pixels long (screen size: legible at any zoom). */
function poseArrow(ctx, view, p, len, color, outline = null) {
  const [sx, sy] = view.toScreen(p.x, p.y), c = Math.cos(p.theta), s = -Math.sin(p.theta);
  const w = len * 0.32;
  ctx.beginPath();
  ctx.moveTo(sx + c * len, sy + s * len);
  ctx.lineTo(sx - c * len * 0.35 - s * w, sy - s * len * 0.35 + c * w);
  ctx.lineTo(sx - c * len * 0.1, sy - s * len * 0.1);
  ctx.lineTo(sx - c * len * 0.35 + s * w, sy - s * len * 0.35 - c * w);
  ctx.closePath();
  ctx.fillStyle = color;
  ctx.fill();
  if (outline) {
    ctx.strokeStyle = outline;
    ctx.lineWidth = 1.5;
    ctx.stroke();
  }
}

function label(ctx, text, x, y, color, align = "left") {
  ctx.font = "bold 12px system-ui, sans-serif";
  ctx.textAlign = align;
  ctx.lineWidth = 3;
  ctx.strokeStyle = "rgba(10, 12, 16, 0.85)";
  ctx.strokeText(text, x, y);
  ctx.fillStyle = color;
  ctx.fillText(text, x, y);
  ctx.textAlign = "left";
}

/** The true robot: a ring (its radius when given) and a heading arrow; label on the left. */
function robotMarker(ctx, view, p, color, text, radiusM) {
  const [sx, sy] = view.toScreen(p.x, p.y);
  const r = Math.max(11, (radiusM || 0) * view.scale);
  ctx.beginPath();
  ctx.arc(sx, sy, r, 0, 2 * Math.PI);
  ctx.fillStyle = color + "2a";
  ctx.fill();
  ctx.strokeStyle = color;
  ctx.lineWidth = 2.5;
  ctx.stroke();
  const c = Math.cos(p.theta), s = -Math.sin(p.theta);
  arrowLine(ctx, sx, sy, sx + c * (r + 14), sy + s * (r + 14), color, 2.5);
  label(ctx, text, sx - r - 5, sy + r + 10, color, "right");
}

/** A pose answer (estimate, goal): a filled arrow with a white outline; label on the right. */
function poseMarker(ctx, view, p, color, text) {
  const [sx, sy] = view.toScreen(p.x, p.y);
  poseArrow(ctx, view, p, 22, color, "#ffffff");
  label(ctx, text, sx + 14, sy + 20, color);
}

function polyline(ctx, view, path, color, width, dash = null) {
  if (!path || path.length < 2) return;
  ctx.beginPath();
  path.forEach((p, i) => {
    const [sx, sy] = view.toScreen(p.x, p.y);
    if (i === 0) ctx.moveTo(sx, sy);
    else ctx.lineTo(sx, sy);
  });
  ctx.strokeStyle = color;
  ctx.lineWidth = width;
  ctx.lineJoin = "round";
  ctx.lineCap = "round";
  ctx.setLineDash(dash || []);
  ctx.stroke();
  ctx.setLineDash([]);
}

function drawScan(ctx, view, pose, scan) {
  const [sx, sy] = view.toScreen(pose.x, pose.y);
  const reach = (0.2 * Math.max(view.width, view.height)) / view.scale; // a no-hit ray's drawn length
  const hits = [], hit = new Path2D(), miss = new Path2D();
  scan.ranges.forEach((r, k) => {
    const a = pose.theta + scan.angle_min + k * scan.angle_increment;
    const [ex, ey] = view.toScreen(pose.x + (r ?? reach) * Math.cos(a), pose.y + (r ?? reach) * Math.sin(a));
    const path = r === null ? miss : hit;
    path.moveTo(sx, sy);
    path.lineTo(ex, ey);
    if (r !== null) hits.push([ex, ey]);
  });
  ctx.lineWidth = 1;
  ctx.strokeStyle = COLORS.scan;
  ctx.stroke(hit);
  ctx.strokeStyle = COLORS.scanMiss;
  ctx.setLineDash([3, 4]);
  ctx.stroke(miss);
  ctx.setLineDash([]);
  ctx.fillStyle = COLORS.hit;
  for (const [ex, ey] of hits) {
    ctx.beginPath();
    ctx.arc(ex, ey, 2.6, 0, 2 * Math.PI);
    ctx.fill();
  }
}

function drawSamples(ctx, view, samples) {
  const max = Math.max(...samples.map((s) => s.density), 1e-300);
  const sorted = [...samples].sort((a, b) => a.density - b.density); // densest on top
  for (const s of sorted) {
    const u = s.density / max;
    ctx.globalAlpha = 0.35 + 0.65 * u;
    poseArrow(ctx, view, s, 11, densityColor(u));
  }
  ctx.globalAlpha = 1;
}

function drawModes(ctx, view, modes) {
  modes.forEach((m, i) => {
    const [sx, sy] = view.toScreen(m.x, m.y);
    const sp = m.spread || { x: 0, y: 0 };
    const rx = Math.max(8, 2 * sp.x * view.scale), ry = Math.max(8, 2 * sp.y * view.scale);
    const color = modeColor(i);
    ctx.beginPath();
    ctx.ellipse(sx, sy, rx, ry, 0, 0, 2 * Math.PI);
    ctx.strokeStyle = color;
    ctx.lineWidth = i === 0 ? 2.5 : 1.8;
    ctx.setLineDash(i === 0 ? [] : [5, 3]);
    ctx.stroke();
    ctx.setLineDash([]);
    if (m.weight >= 0.02) { // lighter modes are in the answer's table
      label(ctx, `${i + 1}: ${(100 * m.weight).toFixed(m.weight < 0.1 ? 1 : 0)}%`, sx + rx + 3, sy - ry - 2, color);
    }
  });
}

/** Draw everything in `s` (map, pose, goal, scan, localize/plan answers, session) into ctx. */
export function render(ctx, view, s) {
  ctx.fillStyle = COLORS.background;
  ctx.fillRect(0, 0, view.width, view.height);
  if (s.map) {
    const m = s.map;
    const [sx, sy] = view.toScreen(m.origin.x, m.origin.y + m.height * m.resolution);
    ctx.imageSmoothingEnabled = false;
    ctx.drawImage(s.mapImage, sx, sy, m.width * m.resolution * view.scale, m.height * m.resolution * view.scale);
    ctx.strokeStyle = "#4a5262";
    ctx.lineWidth = 1;
    ctx.strokeRect(sx, sy, m.width * m.resolution * view.scale, m.height * m.resolution * view.scale);
  }
  const step = drawGrid(ctx, view);
  drawAxes(ctx, view, step);
  const answer = s.session || s.plan;
  if (s.plan && s.plan.candidates && !s.session) {
    for (const c of s.plan.candidates) polyline(ctx, view, c, "rgba(0, 184, 74, 0.16)", 1.2);
  }
  if (s.session) polyline(ctx, view, s.session.trail, COLORS.trail, 2, [2, 5]);
  if (s.scan && s.scanPose) drawScan(ctx, view, s.scanPose, s.scan);
  // The true robot under the answers, so the samples and the estimate on top of it stay visible.
  if (s.pose) robotMarker(ctx, view, s.pose, COLORS.robot, s.session ? "robot (true)" : "robot", s.robotRadius);
  if (s.localize && s.localize.samples) drawSamples(ctx, view, s.localize.samples);
  const modes = (answer && answer.modes) || (s.localize && s.localize.modes);
  if (modes && modes.length) drawModes(ctx, view, modes);
  if (answer && answer.path) {
    polyline(ctx, view, answer.path, "rgba(10, 12, 16, 0.55)", 6);
    polyline(ctx, view, answer.path, COLORS.path, 3.5);
  }
  if (s.goal) poseMarker(ctx, view, s.goal, COLORS.goal, "goal");
  const estimate = answer ? answer.start : s.localize && s.localize.pose;
  if (estimate) poseMarker(ctx, view, estimate, COLORS.estimate, "estimate");
  drawScaleBar(ctx, view);
}
