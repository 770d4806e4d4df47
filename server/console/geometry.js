// Poses, rigid motions and the simulated LIDAR, in the map frame (meters, radians), per the contract:
// a ray starts at the robot and ends at the entry of the first obstacle cell; a ray that leaves the
// map hits nothing (null). A robot inside an obstacle cell gets range 0 on every ray.

export const OCC_FREE = 0;
export const OCC_HIT = 1;
export const OCC_UNKNOWN = 2; // drawn gray, free space for rays (as the server treats it)

/** Angle wrapped to (-pi, pi]. */
export function wrap(a) {
  const w = a - 2 * Math.PI * Math.floor((a + Math.PI) / (2 * Math.PI));
  return w === -Math.PI ? Math.PI : w;
}

/** The motion from pose a to pose b, in a's frame: the odometry a robot at a reports after reaching b. */
export function relative(a, b) {
  const c = Math.cos(a.theta), s = Math.sin(a.theta), ex = b.x - a.x, ey = b.y - a.y;
  return { dx: c * ex + s * ey, dy: -s * ex + c * ey, dtheta: wrap(b.theta - a.theta) };
}

/** Pose p moved by a motion given in p's frame. */
export function compose(p, m) {
  const c = Math.cos(p.theta), s = Math.sin(p.theta);
  return { x: p.x + c * m.dx - s * m.dy, y: p.y + s * m.dx + c * m.dy, theta: wrap(p.theta + m.dtheta) };
}

/** The map cell (row from the bottom, column) holding a point, or null outside the map. */
export function cellAt(map, x, y) {
  const col = Math.floor((x - map.origin.x) / map.resolution);
  const row = Math.floor((y - map.origin.y) / map.resolution);
  if (col < 0 || row < 0 || col >= map.width || row >= map.height) return null;
  return { row, col };
}

export function isObstacle(map, x, y) {
  const cell = cellAt(map, x, y);
  return cell !== null && map.cells[cell.row * map.width + cell.col] === OCC_HIT;
}

/** Range (m) of one ray from (x, y) at map-frame angle `angle`, or null for no hit.
 * Amanatides & Woo traversal in cell units; a robot outside the map starts where the ray enters it. */
export function castRay(map, x, y, angle) {
  const W = map.width, H = map.height, res = map.resolution, cells = map.cells;
  const gx = (x - map.origin.x) / res, gy = (y - map.origin.y) / res;
  let dx = Math.cos(angle), dy = Math.sin(angle);
  if (dx === 0) dx = 1e-300; // an exactly axis-aligned ray: a tiny slope keeps the divisions finite
  if (dy === 0) dy = 1e-300;
  const tx1 = -gx / dx, tx2 = (W - gx) / dx, ty1 = -gy / dy, ty2 = (H - gy) / dy;
  const tEnter = Math.max(Math.min(tx1, tx2), Math.min(ty1, ty2), 0);
  const tExit = Math.min(Math.max(tx1, tx2), Math.max(ty1, ty2));
  if (!(tEnter < tExit)) return null;
  let col = Math.min(Math.max(Math.floor(gx + tEnter * dx), 0), W - 1);
  let row = Math.min(Math.max(Math.floor(gy + tEnter * dy), 0), H - 1);
  if (cells[row * W + col] === OCC_HIT) return tEnter * res;
  const stepX = dx > 0 ? 1 : -1, stepY = dy > 0 ? 1 : -1;
  const tDeltaX = Math.abs(1 / dx), tDeltaY = Math.abs(1 / dy);
  let tMaxX = (col + (dx > 0 ? 1 : 0) - gx) / dx; // distance to the next vertical grid line
  let tMaxY = (row + (dy > 0 ? 1 : 0) - gy) / dy;
  for (;;) {
    let t;
    if (tMaxX < tMaxY) {
      t = tMaxX; col += stepX; tMaxX += tDeltaX;
    } else {
      t = tMaxY; row += stepY; tMaxY += tDeltaY;
    }
    if (col < 0 || row < 0 || col >= W || row >= H) return null;
    if (cells[row * W + col] === OCC_HIT) return t * res;
  }
}

/** A full-circle LaserScan of `numRays` rays from `pose` (ray k at theta + 2 pi k / numRays).
 * `noise` (m): Gaussian range noise from `random` (a () => [0, 1) function), clipped at 0. */
export function castScan(map, pose, numRays, noise = 0, random = Math.random) {
  const increment = (2 * Math.PI) / numRays;
  const ranges = new Array(numRays);
  for (let k = 0; k < numRays; k++) {
    const r = castRay(map, pose.x, pose.y, pose.theta + k * increment);
    ranges[k] = r === null || noise <= 0 ? r : Math.max(0, r + noise * gaussian(random));
  }
  return { ranges, angle_min: 0, angle_increment: increment };
}

function gaussian(random) {
  return Math.sqrt(-2 * Math.log(1 - random())) * Math.cos(2 * Math.PI * random());
}

/** Pose at arclength `s` along a path (linear between poses, heading along the segment). */
export function alongPath(path, s) {
  for (let i = 1; i < path.length; i++) {
    const a = path[i - 1], b = path[i];
    const len = Math.hypot(b.x - a.x, b.y - a.y);
    if (len === 0) continue;
    const theta = Math.atan2(b.y - a.y, b.x - a.x);
    if (s <= len) return { x: a.x + ((b.x - a.x) * s) / len, y: a.y + ((b.y - a.y) * s) / len, theta };
    s -= len;
  }
  return { ...path[path.length - 1] };
}

/** The farthest point of the straight move a -> b that stays out of obstacle cells (checked every
 * quarter cell): a simulated robot stops at a wall instead of driving through it. */
export function clearMove(map, a, b) {
  const len = Math.hypot(b.x - a.x, b.y - a.y);
  const n = Math.max(1, Math.ceil(len / (map.resolution / 4)));
  let ok = 0;
  for (let i = 1; i <= n; i++) {
    const f = i / n;
    if (isObstacle(map, a.x + (b.x - a.x) * f, a.y + (b.y - a.y) * f)) break;
    ok = f;
  }
  return { x: a.x + (b.x - a.x) * ok, y: a.y + (b.y - a.y) * ok, theta: b.theta, blocked: ok < 1 };
}
