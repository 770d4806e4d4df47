"""Scenarios: a world, its raster, a start and a goal pose, the scans and the expert path.

Poses are drawn on the raster (what the models see), in cells whose whole area keeps
`clearance` from every occupied cell and from the map border, so a pose anywhere in such a
cell is safe; one call draws many poses over many rasters without a Python loop.
"""

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy import ndimage

from diffnav.constants import CELL
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.worlds import World, rasterize, sample_world

POSE_CLEARANCE = 2.0 * CELL  # start/goal keep this far from obstacles (more than the expert's inflation)
MIN_START_GOAL_DISTANCE = 0.6  # straight-line start-goal distance, so paths are not trivial
MAX_POSE_TRIES = 20  # goal draws per scenario before the world is discarded


def free_cells(occ: np.ndarray, clearance: float) -> np.ndarray:
    """Cells where any point is at least `clearance` from occupied cells and the border.

    occ (H, W) or (M, H, W) -> same shape, bool. Conservative: the distance between cell
    centers must exceed clearance + a cell's half diagonal + an occupied cell's half diagonal.
    """
    occ = np.asarray(occ, dtype=bool)
    height, width = occ.shape[-2:]
    cell = 2.0 / width
    reach = clearance / cell + np.sqrt(2.0)  # in cells
    radius = int(np.ceil(reach))
    offsets = np.arange(-radius, radius + 1)
    disk = offsets[:, None] ** 2 + offsets[None, :] ** 2 <= reach**2  # (k, k)
    structure = disk.reshape((1,) * (occ.ndim - 2) + disk.shape)
    blocked = ndimage.binary_dilation(occ, structure=structure)
    margin = int(np.ceil(clearance / cell))
    border = np.ones((height, width), dtype=bool)
    border[margin : height - margin, margin : width - margin] = False
    return ~blocked & ~border


def sample_free_pose(
    occ: np.ndarray, rng: np.random.Generator, clearance: float = POSE_CLEARANCE, n: int | None = None
) -> np.ndarray:
    """Uniform random poses in free space with clearance, heading uniform in (-pi, pi].

    occ (H, W) -> (3,) or, with n, (n, 3); occ (M, H, W) -> (M, 3) or (M, n, 3).
    Raises ValueError when a raster has no free cell.
    """
    occ = np.asarray(occ, dtype=bool)
    if occ.ndim not in (2, 3):
        raise ValueError(f"occ must be (H, W) or (M, H, W), got shape {occ.shape}")
    batched = occ.ndim == 3
    free = free_cells(occ, clearance).reshape(-1 if batched else 1, occ.shape[-2] * occ.shape[-1])  # (M, HW)
    counts = free.sum(axis=1)  # (M,)
    if (counts == 0).any():
        empty = np.flatnonzero(counts == 0)
        raise ValueError(f"no free cell with clearance {clearance:.4f} in raster(s) {empty.tolist()}")
    num = 1 if n is None else n
    cells = np.flatnonzero(free)  # all maps' free cells, map-major
    offsets = np.concatenate([[0], np.cumsum(counts)[:-1]])  # (M,)
    pick = offsets[:, None] + (rng.random((len(counts), num)) * counts[:, None]).astype(np.int64)  # (M, n)
    flat = cells[pick] % free.shape[1]
    width = occ.shape[-1]
    cell = 2.0 / width
    row, col = np.divmod(flat, width)
    jitter = rng.random((2,) + flat.shape)
    x = -1.0 + (col + jitter[0]) * cell
    y = -1.0 + (row + jitter[1]) * cell
    phi = np.pi - rng.random(flat.shape) * 2.0 * np.pi  # (-pi, pi]
    poses = np.stack([x, y, phi], axis=-1)  # (M, n, 3)
    if n is None:
        poses = poses[:, 0]
    return poses if batched else poses[0]


@dataclass
class Scenario:
    """One training/test example in the normalized frame."""

    world: World  # exact obstacles
    occupancy: np.ndarray  # (64, 64) bool raster, row 0 = bottom
    start: np.ndarray  # (3,) x, y, phi
    goal: np.ndarray  # (3,) x, y, phi (phi = the path's tangent heading at the goal)
    scan_clean: np.ndarray  # (64,) ranges from start, inf = no hit
    scan_noisy: np.ndarray  # (64,) with Gaussian range noise, inf kept
    path: np.ndarray  # (HORIZON, 3) expert path, path[0] = start


def sample_start_goal(
    occ: np.ndarray, rng: np.random.Generator, min_distance: float = MIN_START_GOAL_DISTANCE
) -> tuple[np.ndarray, np.ndarray] | None:
    """A free start and a free goal position at least `min_distance` apart, or None."""
    try:
        candidates = sample_free_pose(occ, rng, n=MAX_POSE_TRIES + 1)  # (T + 1, 3)
    except ValueError:
        return None
    start, goals = candidates[0], candidates[1:]
    far = np.flatnonzero(np.hypot(*(goals[:, :2] - start[:2]).T) >= min_distance)
    if far.size == 0:
        return None
    return start, goals[far[0]]


def sample_scenario(kind: str, rng: np.random.Generator, discards: Counter | None = None) -> Scenario | None:
    """A full scenario of one world family, or None (the reason is counted in `discards`)."""
    from diffnav.sim.expert import plan_expert

    discards = Counter() if discards is None else discards
    world = sample_world(kind, rng)
    occ = rasterize(world)
    poses = sample_start_goal(occ, rng)
    if poses is None:
        discards["no_start_goal"] += 1
        return None
    start, goal = poses
    path = plan_expert(occ, world, start, goal, rng, discards=discards)
    if path is None:
        return None
    scan_clean = raycast(occ, start)
    return Scenario(
        world=world,
        occupancy=occ,
        start=path[0].copy(),
        goal=path[-1].copy(),
        scan_clean=scan_clean,
        scan_noisy=add_range_noise(scan_clean, rng),
        path=path,
    )
