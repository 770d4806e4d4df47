"""Indoor worlds at metric scale, like the ROS maps robots post: offices, warehouses and shops.

A building (10-40 m a side, 0.05 m cells) is split recursively into rooms and corridors by
walls with doors (as diffnav.sim.floorplan does in the unit square, here in meters with
real door and corridor widths); large regions become halls with rows of shelves and aisles,
and pillars; rooms get clutter (tables, boxes, round things). Around the outer walls lies a
border of unknown cells, as a SLAM map has outside the explored building.

Connectivity by construction: doors are at least DOOR[0] wide, and every shelf, pillar and
piece of clutter keeps GAP from the walls, the doors and every other piece, so a robot of
radius up to GAP / 2 - 2 cells reaches every room (convex obstacles pairwise more than 2r
apart cannot cut free space).

Geometry is kept exact (a diffnav.sim.worlds.World in meters) beside the raster; a cell is an
obstacle when its center lies inside a primitive.
"""

from dataclasses import dataclass, field

import numpy as np

from diffnav.maps import OccupancyMap
from diffnav.sim.worlds import World

RESOLUTION = 0.05  # meters per cell
SIZE = (10.0, 40.0)  # meters, each side of the map
UNKNOWN_BORDER = (0.3, 2.5)  # meters of unknown space outside the outer walls, per side
WALL = (0.1, 0.2)  # wall thickness
DOOR = (0.8, 1.4)  # door width
CORRIDOR = (1.4, 2.6)  # corridor width
MIN_ROOM = 3.0  # regions are not split below this side
MAX_ROOM = 12.0  # regions longer than this are always split (unless they become halls)
HALL_AREA = 80.0  # square meters: larger leaves may become halls with shelves
GAP = 0.6  # least free gap between any two obstacles that are not walls, and from them to walls and doors
SHELF_DEPTH = (0.4, 1.0)
AISLE = (1.0, 2.2)  # between shelf rows (>= GAP)
PILLAR = (0.25, 0.5)  # side of square pillars / diameter of round ones
CLUTTER = (0, 6)  # pieces per room (inclusive)


@dataclass
class IndoorWorld:
    """A metric indoor map: obstacles, what is known, and the exact geometry."""

    occ_map: OccupancyMap  # obstacles (True), row 0 at origin_y, as the server sees the map
    known: np.ndarray  # (H, W) bool: inside the building (free or obstacle); outside = unknown
    world: World  # the exact primitives, meters in the map frame
    rooms: list = field(default_factory=list)  # (x0, y0, x1, y1) leaf regions, meters
    doors: list = field(default_factory=list)  # (x, y, width, axis) door centers; axis 0: in a wall x = const

    @property
    def free(self) -> np.ndarray:
        """Known free cells.  # (H, W) bool"""
        return self.known & ~self.occ_map.grid

    def occupancy_data(self) -> np.ndarray:
        """The OccupancyGrid form's values: 100 obstacle, 0 free, -1 unknown.  # (H, W) int8, row 0 bottom"""
        data = np.where(self.occ_map.grid, 100, 0).astype(np.int8)
        data[~self.known] = -1
        return data

    def map_server_image(self) -> np.ndarray:
        """The trinary map_server image (map_saver's values): 0 obstacle, 254 free, 205 unknown;
        top row first.  # (H, W) uint8"""
        image = np.where(self.occ_map.grid, 0, 254).astype(np.uint8)
        image[~self.known] = 205
        return np.flipud(image)

    def cell_centers(self, rows: np.ndarray, cols: np.ndarray) -> np.ndarray:
        """Map-frame centers of cells.  # (K,), (K,) -> (K, 2)"""
        m = self.occ_map
        return np.stack(
            [m.origin_x + (cols + 0.5) * m.resolution, m.origin_y + (rows + 0.5) * m.resolution], 1
        )


@dataclass
class _Plan:
    walls: list = field(default_factory=list)  # (x0, y0, x1, y1)
    doors: list = field(default_factory=list)  # (x, y, width, axis)
    rooms: list = field(default_factory=list)  # (x0, y0, x1, y1) leaves, inner faces of their walls
    wall: float = 0.15


def _wall_with_doors(plan: _Plan, rng, axis: int, pos: float, lo: float, hi: float) -> None:
    """A wall at coordinate `pos` of `axis` (0: x = pos) from lo to hi, with one door (two when long)."""
    half = plan.wall / 2
    count = 2 if hi - lo > 14.0 else 1
    widths = rng.uniform(*DOOR, size=count)
    bounds = np.linspace(lo, hi, count + 1)
    cuts = [lo]
    for k in range(count):  # each door in its own share of the wall, clear of the wall's ends
        a, b = bounds[k] + widths[k] / 2 + GAP, bounds[k + 1] - widths[k] / 2 - GAP
        center = rng.uniform(a, b) if b > a else (bounds[k] + bounds[k + 1]) / 2
        cuts += [center - widths[k] / 2, center + widths[k] / 2]
        plan.doors.append((pos, center, widths[k], 0) if axis == 0 else (center, pos, widths[k], 1))
    cuts.append(hi)
    for a, b in zip(cuts[::2], cuts[1::2], strict=True):
        plan.walls.append((pos - half, a, pos + half, b) if axis == 0 else (a, pos - half, b, pos + half))


def _blocks_door(plan: _Plan, axis: int, pos: float, lo: float, hi: float) -> bool:
    """Would a wall at `pos` of `axis` run into (or end in) an existing door, or pass too close?"""
    for x, y, width, door_axis in plan.doors:
        along, across = (x, y) if axis == 0 else (y, x)
        if (
            door_axis != axis
            and abs(along - pos) < width / 2 + GAP + plan.wall
            and lo - GAP <= across <= hi + GAP
        ):
            return True
    return False


def _split(plan: _Plan, rng, box: tuple, depth: int) -> None:
    """Partition `box` (inner faces of its walls) recursively; leaves become rooms."""
    x0, y0, x1, y1 = box
    axis = 0 if x1 - x0 >= y1 - y0 else 1  # cut across the longer side
    lo, hi = (x0, x1) if axis == 0 else (y0, y1)
    side_lo, side_hi = (y0, y1) if axis == 0 else (x0, x1)
    length, area = hi - lo, (x1 - x0) * (y1 - y0)
    corridor = length > 2 * MIN_ROOM + CORRIDOR[1] + 2 * plan.wall and rng.random() < 0.35
    gap = rng.uniform(*CORRIDOR) + plan.wall if corridor else 0.0
    must = length > MAX_ROOM and not (area > HALL_AREA and rng.random() < 0.3)
    if length < 2 * MIN_ROOM + gap + plan.wall or (not must and (depth >= 4 or rng.random() < 0.25)):
        plan.rooms.append(box)
        return
    for _ in range(20):
        pos = rng.uniform(lo + MIN_ROOM + gap / 2 + plan.wall / 2, hi - MIN_ROOM - gap / 2 - plan.wall / 2)
        cuts = (pos - gap / 2, pos + gap / 2) if corridor else (pos,)
        if not any(_blocks_door(plan, axis, cut, side_lo, side_hi) for cut in cuts):
            break
    else:
        plan.rooms.append(box)
        return
    for cut in cuts:
        _wall_with_doors(plan, rng, axis, cut, side_lo, side_hi)
    half = plan.wall / 2
    for a, b in ((lo, cuts[0] - half), (cuts[-1] + half, hi)):
        _split(plan, rng, (a, y0, b, y1) if axis == 0 else (x0, a, x1, b), depth + 1)


def _fits(center, radius, room, placed, doors) -> bool:
    """A piece of bounding radius `radius` at `center` keeps GAP from the room's walls, placed pieces
    (center, radius) and doors."""
    x0, y0, x1, y1 = room
    cx, cy = center
    if min(cx - x0, x1 - cx, cy - y0, y1 - cy) < radius + GAP:
        return False
    if any(np.hypot(cx - px, cy - py) < radius + pr + GAP for (px, py), pr in placed):
        return False
    return all(np.hypot(cx - x, cy - y) >= radius + w / 2 + GAP + 0.5 for x, y, w, _ in doors)


def _hall(rng, room, doors, rects, circles) -> None:
    """Rows of shelves along the hall's longer side, aisles between them, cross aisles at the ends
    and in the middle, and pillars where they fit."""
    x0, y0, x1, y1 = room
    along_x = x1 - x0 >= y1 - y0
    a0, a1, b0, b1 = (x0, x1, y0, y1) if along_x else (y0, y1, x0, x1)
    depth, aisle = rng.uniform(*SHELF_DEPTH), rng.uniform(*AISLE)
    end_gap = max(GAP, DOOR[1]) + 0.4  # cross aisles along the walls, wide enough for the doors' reach
    b = b0 + end_gap
    cross = (a0 + a1) / 2 if a1 - a0 > 16.0 else None  # a middle cross aisle in long halls
    while b + depth <= b1 - end_gap:
        spans = (
            [(a0 + end_gap, a1 - end_gap)]
            if cross is None
            else [(a0 + end_gap, cross - 1.0), (cross + 1.0, a1 - end_gap)]
        )
        for s0, s1 in spans:
            if s1 - s0 < 1.0:
                continue
            center = ((s0 + s1) / 2, b + depth / 2) if along_x else (b + depth / 2, (s0 + s1) / 2)
            half = ((s1 - s0) / 2, depth / 2) if along_x else (depth / 2, (s1 - s0) / 2)
            rects.append((*center, *half, 0.0))  # end_gap from every wall, so from every door too
        b += depth + aisle
    spacing = rng.uniform(4.0, 8.0)
    size = rng.uniform(*PILLAR)
    for px in np.arange(x0 + spacing / 2, x1, spacing):
        for py in np.arange(y0 + spacing / 2, y1, spacing):
            if _fits((px, py), size * 0.75, room, [], doors) and not any(
                abs(px - r[0]) < r[2] + size / 2 + GAP and abs(py - r[1]) < r[3] + size / 2 + GAP
                for r in rects
            ):
                if rng.random() < 0.5:
                    rects.append((px, py, size / 2, size / 2, 0.0))
                else:
                    circles.append((px, py, size / 2))


def _clutter(rng, room, doors, rects, circles) -> None:
    """Tables, boxes and round things inside a room, each clear of walls, doors and each other."""
    placed = []
    for _ in range(int(rng.integers(CLUTTER[0], CLUTTER[1] + 1))):
        for _ in range(10):
            round_thing = rng.random() < 0.35
            size = rng.uniform(0.15, 0.4) if round_thing else rng.uniform([0.15, 0.15], [0.6, 0.4])
            radius = float(size) if round_thing else float(np.hypot(*size))
            center = rng.uniform([room[0], room[1]], [room[2], room[3]])
            if _fits(center, radius, room, placed, doors):
                placed.append((center, radius))
                if round_thing:
                    circles.append((*center, size))
                else:
                    rects.append((*center, *size, rng.uniform(-np.pi, np.pi)))
                break


def _paint(shape, res: float, origin: np.ndarray, world: World) -> np.ndarray:
    """Cells whose centers lie inside a primitive, each primitive on its own bounding window.  # (H, W)"""
    grid = np.zeros(shape, bool)
    for kind, prims in (("c", world.circles), ("r", world.rects)):
        for p in prims:
            reach = p[2] if kind == "c" else np.hypot(p[2], p[3])
            c0, r0 = np.floor((p[:2] - reach - origin) / res).astype(int)
            c1, r1 = np.ceil((p[:2] + reach - origin) / res).astype(int) + 1
            c0, r0, c1, r1 = max(c0, 0), max(r0, 0), min(c1, shape[1]), min(r1, shape[0])
            if c1 <= c0 or r1 <= r0:
                continue
            xs = origin[0] + (np.arange(c0, c1) + 0.5) * res
            ys = origin[1] + (np.arange(r0, r1) + 0.5) * res
            dx, dy = xs[None, :] - p[0], ys[:, None] - p[1]
            if kind == "c":
                inside = dx**2 + dy**2 < p[2] ** 2
            else:
                cos, sin = np.cos(p[4]), np.sin(p[4])
                inside = (np.abs(cos * dx + sin * dy) < p[2]) & (np.abs(cos * dy - sin * dx) < p[3])
            grid[r0:r1, c0:c1] |= inside
    return grid


def sample_indoor(rng: np.random.Generator, resolution: float = RESOLUTION, size=None) -> IndoorWorld:
    """A random indoor world; `size` (width, height) in meters, else drawn from SIZE."""
    width, height = rng.uniform(*SIZE, size=2) if size is None else size
    cols, rows = int(round(width / resolution)), int(round(height / resolution))
    border = rng.uniform(*UNKNOWN_BORDER, size=4)  # left, bottom, right, top
    plan = _Plan(wall=float(rng.uniform(*WALL)))
    half = plan.wall / 2
    outer = (border[0], border[1], width - border[2], height - border[3])  # centerlines of the outer walls
    inner = (outer[0] + half, outer[1] + half, outer[2] - half, outer[3] - half)
    _split(plan, rng, inner, 0)
    x0, y0, x1, y1 = outer
    plan.walls += [
        (x0 - half, y0 - half, x1 + half, y0 + half),
        (x0 - half, y1 - half, x1 + half, y1 + half),
        (x0 - half, y0 - half, x0 + half, y1 + half),
        (x1 - half, y0 - half, x1 + half, y1 + half),
    ]
    rects, circles = [], []
    for room in plan.rooms:
        area = (room[2] - room[0]) * (room[3] - room[1])
        if area > HALL_AREA and min(room[2] - room[0], room[3] - room[1]) > 6.0:
            _hall(rng, room, plan.doors, rects, circles)
        else:
            _clutter(rng, room, plan.doors, rects, circles)
    boxes = np.array(plan.walls, dtype=np.float64)  # (K, 4)
    walls = np.stack(
        [
            (boxes[:, 0] + boxes[:, 2]) / 2,
            (boxes[:, 1] + boxes[:, 3]) / 2,
            (boxes[:, 2] - boxes[:, 0]) / 2,
            (boxes[:, 3] - boxes[:, 1]) / 2,
            np.zeros(len(boxes)),
        ],
        axis=1,
    )
    # A map frame with its origin away from zero, as map_server maps often have.
    origin = np.round(rng.uniform(-20.0, 5.0, size=2) / resolution) * resolution
    world = World(
        circles=np.array(circles).reshape(-1, 3) + [*origin, 0.0],
        rects=np.concatenate([walls, np.array(rects).reshape(-1, 5)]) + [*origin, 0, 0, 0],
    )
    grid = _paint((rows, cols), resolution, origin, world)
    xs = (np.arange(cols) + 0.5) * resolution
    ys = (np.arange(rows) + 0.5) * resolution
    known = ((xs >= x0 - half) & (xs <= x1 + half))[None, :] & ((ys >= y0 - half) & (ys <= y1 + half))[
        :, None
    ]
    ox, oy = origin
    rooms = [(a + ox, b + oy, c + ox, d + oy) for a, b, c, d in plan.rooms]
    doors = [(x + ox, y + oy, w, a) for x, y, w, a in plan.doors]
    return IndoorWorld(OccupancyMap(grid, resolution, ox, oy), known | grid, world, rooms, doors)


def free_poses(indoor: IndoorWorld, count: int, rng: np.random.Generator, clearance: float) -> np.ndarray:
    """Uniform poses in known free space at least `clearance` from every obstacle cell's square
    (a pose anywhere in a cell whose center clears clearance + half a diagonal).  # (count, 3) metric"""
    from scipy import ndimage

    res = indoor.occ_map.resolution
    dist = ndimage.distance_transform_edt(~indoor.occ_map.grid, sampling=res)
    cells = np.flatnonzero(indoor.free.ravel() & (dist.ravel() >= clearance + np.sqrt(2.0) * res))
    if cells.size == 0:
        raise ValueError(f"no free cell with clearance {clearance} m")
    rows, cols = np.divmod(rng.choice(cells, size=count), indoor.occ_map.width)
    xy = indoor.cell_centers(rows, cols) + (rng.random((count, 2)) - 0.5) * res
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, size=(count, 1))], axis=1)


def localizer_batch(
    rng: np.random.Generator,
    maps: int,
    poses_per_map: int,
    range_max: float = 12.0,
    noise_std: float = 0.02,
    drop_prob: float = 0.02,
    map_size: int = 64,
) -> dict:
    """A localizer training batch on fresh indoor worlds, as the server sees a real map: the
    max-pooled model raster (diffnav.maps.resample_to_raster), poses in the normalized frame,
    and scans cast on the full-resolution map like a real LIDAR's (range_max, noise, dropped
    returns), normalized as the engine normalizes a LaserScan (no return = NO_HIT_RANGE).

    The same keys and shapes as diffnav.train.data.LocalizerStream.next(): occupancy
    (M, 1, S, S) float32, x0 (B, 1, 3) float32, scan (B, R) float32, map_index (B,) int64.
    """
    from diffnav.constants import NO_HIT_RANGE, RAY_ANGLES
    from diffnav.maps import resample_to_raster
    from diffnav.sim.lidar import lidar_returns, raycast_metric

    rasters, poses, scans = [], [], []
    for _ in range(maps):
        indoor = sample_indoor(rng)
        raster, frame = resample_to_raster(indoor.occ_map, map_size)
        metric = free_poses(indoor, poses_per_map, rng, clearance=0.2)  # (K, 3)
        ranges = lidar_returns(
            raycast_metric(indoor.occ_map, metric, np.array(RAY_ANGLES)), rng, range_max, noise_std, drop_prob
        )
        rasters.append(raster)
        poses.append(frame.to_norm(metric))
        scans.append(
            np.where(np.isfinite(ranges), np.minimum(frame.range_to_norm(ranges), NO_HIT_RANGE), NO_HIT_RANGE)
        )
    return {
        "occupancy": np.stack(rasters)[:, None].astype(np.float32),
        "x0": np.concatenate(poses)[:, None].astype(np.float32),
        "scan": np.concatenate(scans).astype(np.float32),
        "map_index": np.repeat(np.arange(maps), poses_per_map),
    }
