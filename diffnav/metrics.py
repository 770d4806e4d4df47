"""The paper's success criteria (section V), for evaluation and held-out checks in training.

A plan succeeds when its path is well formed, collision-free against the exact obstacles
(intrusion of at most half a pixel), reaches the goal, and its first pose localizes the
robot within the tolerance: |dx|, |dy| <= tol * map width and |dphi| <= tol * 2 pi.
All positions are in the normalized frame [-1, 1]^2 (docs/DESIGN.md).
"""

from dataclasses import dataclass

import numpy as np

from diffnav.constants import CELL
from diffnav.se2 import wrap_angle

MAP_WIDTH = 2.0  # side of the normalized square, the unit of the position tolerance
COLLISION_DEPTH = CELL / 2  # deeper intrusion than half a pixel is a collision (the paper's rule)
INTRUSION_SPACING = CELL / 16  # densification step: signed distance is 1-Lipschitz, so <= CELL/32 error
MAX_INTRUSION_POINTS = 100_000  # per path; longer paths (> ~200 map widths) are sampled coarser
GOAL_TOL = 0.02  # the goal is an input, not an estimate: reach it within the finest tolerance
MAX_STEP_RATIO = 3.0  # well formed: no step longer than this times the mean step ...
MIN_STEP_BOUND = 2 * CELL  # ... or two pixels, whichever is larger (short paths jitter)
MAP_SLACK = CELL / 2  # well formed: poses stay within the map, up to half a pixel outside


def path_length(path: np.ndarray) -> np.ndarray:
    """Length of the xy polyline.  # (..., N, 3) -> (...)"""
    path = np.asarray(path, dtype=np.float64)
    return np.linalg.norm(np.diff(path[..., :2], axis=-2), axis=-1).sum(axis=-1)


def _densify(xy: np.ndarray) -> np.ndarray:
    """Points along the polyline at most INTRUSION_SPACING apart, poses included.  # (N, 2) -> (M, 2)"""
    seg = np.diff(xy, axis=0)  # (N - 1, 2)
    spacing = max(INTRUSION_SPACING, np.linalg.norm(seg, axis=1).sum() / MAX_INTRUSION_POINTS)
    num = np.maximum(np.ceil(np.linalg.norm(seg, axis=1) / spacing).astype(np.int64), 1)  # (N - 1,)
    owner = np.repeat(np.arange(len(seg)), num)  # segment of each point
    frac = (np.arange(num.sum()) - np.repeat(np.cumsum(num) - num, num)) / np.repeat(num, num)
    return np.concatenate([xy[owner] + frac[:, None] * seg[owner], xy[-1:]])


def path_intrusion(world, path: np.ndarray) -> float:
    """Deepest intrusion of the path into the world's exact obstacles (0 when clear).

    `world` is a diffnav.sim.worlds.World (anything with signed_distance((..., 2)) -> (...)).
    The straight segments between poses are sampled every INTRUSION_SPACING. A path with
    non-finite poses intrudes infinitely.
    """
    path = _check_path(path)
    if not np.isfinite(path).all():
        return float("inf")
    points = _densify(path[:, :2]) if len(path) > 1 else path[:, :2]
    return float(max(0.0, -np.min(world.signed_distance(points))))


def collides(world, path: np.ndarray) -> bool:
    """The paper's collision rule: intrusion deeper than half a pixel."""
    return path_intrusion(world, path) > COLLISION_DEPTH


def localization_ok(est: np.ndarray, true: np.ndarray, tol: float) -> np.ndarray:
    """Per axis: |dx|, |dy| <= tol * MAP_WIDTH and |wrap(dphi)| <= tol * 2 pi.  # (..., 3) -> (...)"""
    if not tol > 0:
        raise ValueError(f"tolerance must be positive, got {tol}")
    err = np.asarray(est, dtype=np.float64) - np.asarray(true, dtype=np.float64)
    if err.shape[-1] != 3:
        raise ValueError(f"poses must end in (x, y, phi), got shape {err.shape}")
    position_ok = (np.abs(err[..., :2]) <= tol * MAP_WIDTH).all(axis=-1)
    return position_ok & (np.abs(wrap_angle(err[..., 2])) <= tol * 2 * np.pi)


def has_jump(paths: np.ndarray) -> np.ndarray:
    """Whether a step is longer than max(MAX_STEP_RATIO * mean step, MIN_STEP_BOUND).  # (..., N, 3) -> (...)

    Paths are trained with near-uniform arclength spacing, so a long step is a teleport, not
    a path. Sample selection rejects such samples like colliding ones (a robot cannot follow
    them). Non-finite steps count as jumps.
    """
    paths = np.asarray(paths, dtype=np.float64)
    d = paths[..., 1:, :2] - paths[..., :-1, :2]  # (..., N - 1, 2)
    steps = np.sqrt((d * d).sum(axis=-1))  # (..., N - 1)
    if steps.shape[-1] == 0:
        return np.zeros(steps.shape[:-1], bool)
    bound = np.maximum(MAX_STEP_RATIO * (steps.sum(axis=-1) / steps.shape[-1]), MIN_STEP_BOUND)  # the mean
    return ~(steps.max(axis=-1) <= bound)


def well_formed(path: np.ndarray) -> bool:
    """Finite poses inside the map (up to MAP_SLACK) and no jump (`has_jump`)."""
    path = _check_path(path)
    if not np.isfinite(path).all() or np.abs(path[:, :2]).max() > 1.0 + MAP_SLACK:
        return False
    return not bool(has_jump(path))


def reaches_goal(path: np.ndarray, goal: np.ndarray, tol: float = GOAL_TOL) -> bool:
    """The last pose's position is within tol * MAP_WIDTH of the goal on each axis (heading free:
    the expert ends on the path's tangent, not on a prescribed heading)."""
    path = _check_path(path)
    gap = np.abs(path[-1, :2] - np.asarray(goal, dtype=np.float64)[:2])
    return bool((gap <= tol * MAP_WIDTH).all())


@dataclass(frozen=True)
class PlanOutcome:
    """Each criterion of one plan, so evaluation can report why plans fail."""

    well_formed: bool  # finite, inside the map, no jumps
    collision_free: bool  # intrusion <= COLLISION_DEPTH against the exact obstacles
    reaches_goal: bool  # last position within the goal tolerance
    localized: bool  # first pose within the localization tolerance of the true start
    intrusion: float  # deepest intrusion, normalized units
    length: float  # xy length of the path

    @property
    def success(self) -> bool:
        return self.well_formed and self.collision_free and self.reaches_goal and self.localized


def evaluate_plan(
    world, path: np.ndarray, start: np.ndarray, goal: np.ndarray, loc_tol: float, goal_tol: float = GOAL_TOL
) -> PlanOutcome:
    """All success criteria of one planned path against the true start pose and the goal."""
    path = _check_path(path)
    intrusion = path_intrusion(world, path)
    return PlanOutcome(
        well_formed=well_formed(path),
        collision_free=intrusion <= COLLISION_DEPTH,
        reaches_goal=reaches_goal(path, goal, goal_tol),
        localized=bool(localization_ok(path[0], start, loc_tol)),
        intrusion=intrusion,
        length=float(path_length(path)),
    )


def plan_success(
    world, path: np.ndarray, start: np.ndarray, goal: np.ndarray, loc_tol: float, goal_tol: float = GOAL_TOL
) -> bool:
    """The paper's success: well formed, collision-free, reaching the goal, start localized."""
    return evaluate_plan(world, path, start, goal, loc_tol, goal_tol).success


def _check_path(path: np.ndarray) -> np.ndarray:
    path = np.asarray(path, dtype=np.float64)
    if path.ndim != 2 or path.shape[1] != 3 or len(path) == 0:
        raise ValueError(f"a path must have shape (N, 3) with N >= 1, got {path.shape}")
    return path
