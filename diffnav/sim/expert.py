"""The expert planner that makes the demonstrations (paper, section "Dataset Generation").

Three steps: a shortest grid path (scikit-image's C-backed minimum-cost-path search on the
raster, obstacles inflated by a clearance), a clamped cubic B-spline fitted to it and
optimized by nonlinear least squares on its control points (clearance from a distance
transform, length, smoothness; the end control points pinned to start and goal), and
heading assignment: the start heading turns linearly in arclength, the shortest way round,
into the spline's tangent heading at the goal. The result is checked against the exact
geometry with the paper's half-pixel rule; invalid scenarios are discarded and counted.
"""

from collections import Counter
from dataclasses import dataclass

import numpy as np
from scipy import ndimage
from scipy.interpolate import BSpline, make_lsq_spline
from scipy.optimize import least_squares
from skimage.graph import MCP_Geometric

from diffnav.constants import CELL, HORIZON
from diffnav.se2 import wrap_angle
from diffnav.sim.worlds import World

_FAR = 4.0  # distance field value of a map without obstacles (beyond the square's diagonal)


@dataclass(frozen=True)
class ExpertConfig:
    """Knobs of the expert planner (normalized units unless noted)."""

    inflation: float = 1.5 * CELL  # grid cells closer than this (center to center) to an obstacle are blocked
    proximity_cost: float = 2.0  # extra grid cost next to obstacles, fading out over proximity_range
    proximity_range: float = 4.0 * CELL  # distance over which the extra grid cost fades to zero
    control_spacing: float = 0.15  # about one spline control point per this much A* path length
    min_controls: int = 6  # control points of the shortest paths
    max_controls: int = 20  # control points of the longest paths
    samples: int = 64  # spline samples that carry the clearance and length residuals
    safe_distance: float = 2.5 * CELL  # clearance below which the obstacle residual is active
    w_obstacle: float = 10.0  # weight of the clearance hinge residual
    w_length: float = 1.0  # weight of the segment-length residuals (shortens and evens out the path)
    w_smooth: float = 1.0  # weight of the control points' second differences
    max_nfev: int = 30  # least-squares evaluations
    check_spacing: float = CELL / 8  # spacing of the dense samples for the exact collision check
    max_intrusion: float = CELL / 2  # the paper's rule: deeper intrusion into an obstacle is a collision


def plan_expert(
    occ: np.ndarray,
    world: World,
    start: np.ndarray,
    goal: np.ndarray,
    rng: np.random.Generator | None = None,
    discards: Counter | None = None,
    config: ExpertConfig = ExpertConfig(),
) -> np.ndarray | None:
    """An expert path (HORIZON, 3) from `start` (x, y, phi) to `goal` (x, y), or None.

    The goal's heading is ignored: the path ends on its own tangent heading. `rng` is
    accepted for the simulator's common signature; the planner itself is deterministic.
    A discarded scenario's reason is counted in `discards`.
    """
    discards = Counter() if discards is None else discards
    start = np.asarray(start, dtype=np.float64)
    goal = np.asarray(goal, dtype=np.float64)
    occ = np.asarray(occ, dtype=bool)
    if np.hypot(*(goal[:2] - start[:2])) < CELL:
        discards["degenerate"] += 1
        return None
    sdf = _raster_signed_distance(occ)  # (H, W)
    grid_path = _grid_path(occ, sdf, start[:2], goal[:2], config)
    if grid_path is None:
        discards["no_grid_path"] += 1
        return None
    controls, knots = _fit_spline(grid_path, start[:2], goal[:2], config)
    controls = _optimize(controls, knots, sdf, config)
    spline = BSpline(knots, controls, 3)
    velocity = spline.derivative()
    # |spline'(u)| is bounded by its control points' norms (convex hull): a sure sample spacing.
    max_speed = np.hypot(*velocity.c.T).max()
    dense = spline(np.linspace(0.0, 1.0, int(np.ceil(max_speed / config.check_spacing)) + 2))  # (P, 2)
    tangent = velocity(1.0)
    if np.hypot(*tangent) < 1e-9:
        discards["degenerate"] += 1
        return None
    path = _resample_with_headings(dense, start[2], float(np.arctan2(tangent[1], tangent[0])))
    # Both the spline and the stored poses joined by straight segments (as evaluation sees them).
    checked = np.concatenate([dense, densify(path[:, :2], config.check_spacing)])
    if np.abs(checked).max() > 1.0:
        discards["leaves_map"] += 1
        return None
    if world.signed_distance(checked).min() < -config.max_intrusion:
        discards["collision"] += 1
        return None
    return path


def densify(points: np.ndarray, spacing: float) -> np.ndarray:
    """A polyline resampled so that consecutive points are at most `spacing` apart.  # (L, 2) -> (P, 2)"""
    seg = np.hypot(*np.diff(points, axis=0).T)
    arc = np.concatenate([[0.0], np.cumsum(seg)])
    s = np.linspace(0.0, arc[-1], int(np.ceil(arc[-1] / spacing)) + 2)
    return np.stack([np.interp(s, arc, points[:, 0]), np.interp(s, arc, points[:, 1])], axis=-1)


def _raster_signed_distance(occ: np.ndarray) -> np.ndarray:
    """Approximate signed distance to the obstacles at cell centers, from the raster.  # (H, W)

    Distance between free and occupied cell centers, shifted by half a cell so that the
    zero level lies between them, where the obstacle boundary is.
    """
    cell = 2.0 / occ.shape[1]
    if not occ.any():
        return np.full(occ.shape, _FAR)
    outside = ndimage.distance_transform_edt(~occ) * cell
    inside = ndimage.distance_transform_edt(occ) * cell
    return np.where(occ, -inside, outside) + np.where(occ, 0.5, -0.5) * cell


def _to_cell(xy: np.ndarray, shape: tuple[int, int]) -> tuple[int, int]:
    """(row, col) of the cell holding a point."""
    height, width = shape
    col = int(np.clip(np.floor((xy[0] + 1.0) * width / 2.0), 0, width - 1))
    row = int(np.clip(np.floor((xy[1] + 1.0) * height / 2.0), 0, height - 1))
    return row, col


def _grid_path(
    occ: np.ndarray, sdf: np.ndarray, start: np.ndarray, goal: np.ndarray, config: ExpertConfig
) -> np.ndarray | None:
    """Shortest 8-connected path of cell centers through the inflated raster, or None.  # (L, 2)"""
    center_distance = sdf + 0.5 * (2.0 / occ.shape[1])  # back to center-to-center distance
    proximity = np.clip(1.0 - center_distance / config.proximity_range, 0.0, 1.0)
    costs = np.where(center_distance < config.inflation, np.inf, 1.0 + config.proximity_cost * proximity)
    start_cell, goal_cell = _to_cell(start, occ.shape), _to_cell(goal, occ.shape)
    if not (np.isfinite(costs[start_cell]) and np.isfinite(costs[goal_cell])):
        return None
    mcp = MCP_Geometric(costs, fully_connected=True)
    cumulative, _ = mcp.find_costs([start_cell], [goal_cell])
    if not np.isfinite(cumulative[goal_cell]):
        return None
    cells = np.array(mcp.traceback(goal_cell), dtype=np.float64)  # (L, 2) row, col
    cell = 2.0 / occ.shape[1]
    points = np.stack([-1.0 + (cells[:, 1] + 0.5) * cell, -1.0 + (cells[:, 0] + 0.5) * cell], axis=-1)
    # The exact start and goal replace their cells' centers.
    return np.concatenate([start[None], points[1:-1], goal[None]])


def _fit_spline(
    path: np.ndarray, start: np.ndarray, goal: np.ndarray, config: ExpertConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Clamped cubic B-spline least-squares fit to the grid path, ends pinned.  # (n, 2), (n + 4,)"""
    seg = np.hypot(*np.diff(path, axis=0).T)
    length = seg.sum()
    u = np.concatenate([[0.0], np.cumsum(seg)]) / length  # arclength parameter of the grid points
    count = int(np.clip(round(length / config.control_spacing), config.min_controls, config.max_controls))
    # Fewer distinct samples than controls (short paths): densify by linear interpolation.
    dense_u = np.linspace(0.0, 1.0, max(4 * count, len(path)))
    dense = np.stack([np.interp(dense_u, u, path[:, 0]), np.interp(dense_u, u, path[:, 1])], axis=-1)
    knots = np.concatenate([np.zeros(3), np.linspace(0.0, 1.0, count - 2), np.ones(3)])
    controls = make_lsq_spline(dense_u, dense, knots, k=3).c  # (n, 2)
    controls[0], controls[-1] = start, goal
    return controls, knots


def _optimize(controls: np.ndarray, knots: np.ndarray, sdf: np.ndarray, config: ExpertConfig) -> np.ndarray:
    """Least squares on the interior control points (end control points stay pinned)."""
    count = len(controls)
    u = np.linspace(0.0, 1.0, config.samples)
    basis = BSpline.design_matrix(u, knots, 3).toarray()  # (S, n) samples = basis @ controls
    seg_basis = np.diff(basis, axis=0)  # (S - 1, n) segment vectors = seg_basis @ controls
    second = np.diff(np.eye(count), n=2, axis=0)  # (n - 2, n) second differences
    pinned = np.zeros_like(controls)
    pinned[0], pinned[-1] = controls[0], controls[-1]
    interior = basis[:, 1:-1]  # (S, n - 2)
    # The length and smoothness residuals are linear: their Jacobian rows are constant.
    # Rows are ordered (segment, axis), columns (interior control point, axis).
    linear_jac = np.concatenate(
        [
            config.w_length * np.kron(seg_basis[:, 1:-1], np.eye(2)),
            config.w_smooth * np.kron(second[:, 1:-1], np.eye(2)),
        ]
    )
    cache = {}

    def full(z: np.ndarray) -> np.ndarray:
        c = pinned.copy()
        c[1:-1] = z.reshape(-1, 2)
        return c

    def distance(z: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Control points, distance and its gradient at the samples; the Jacobian reuses the last call."""
        key = z.tobytes()
        if key not in cache:
            cache.clear()
            c = full(z)
            cache[key] = (c, *_bilinear(sdf, basis @ c))
        return cache[key]

    def residuals(z: np.ndarray) -> np.ndarray:
        c, dist, _ = distance(z)
        gap = np.maximum(config.safe_distance - dist, 0.0)  # (S,)
        linear = np.concatenate(
            [config.w_length * (seg_basis @ c).ravel(), config.w_smooth * (second @ c).ravel()]
        )
        return np.concatenate([config.w_obstacle * gap, linear])

    def jacobian(z: np.ndarray) -> np.ndarray:
        _, dist, grad = distance(z)  # (S,), (S, 2)
        active = dist < config.safe_distance  # (S,)
        # d gap_s / d c_{i, a} = -active_s * grad_{s, a} * basis_{s, i}
        obstacle = -(active[:, None, None] * interior[:, :, None] * grad[:, None, :]).reshape(len(u), -1)
        return np.concatenate([config.w_obstacle * obstacle, linear_jac])

    result = least_squares(residuals, controls[1:-1].ravel(), jac=jacobian, max_nfev=config.max_nfev)
    return full(result.x)


def _bilinear(field: np.ndarray, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Bilinear interpolation of a cell-center field and its exact gradient.  # (S, 2) -> (S,), (S, 2)

    Written out (not ndimage.map_coordinates) because the optimizer needs the derivative of
    the very interpolant it minimizes. Points beyond the outer cell centers are clamped.
    """
    height, width = field.shape
    raw_cols = (points[:, 0] + 1.0) * width / 2.0 - 0.5
    raw_rows = (points[:, 1] + 1.0) * height / 2.0 - 0.5
    cols, rows = np.clip(raw_cols, 0.0, width - 1.0), np.clip(raw_rows, 0.0, height - 1.0)
    c0 = np.minimum(cols.astype(np.int64), width - 2)
    r0 = np.minimum(rows.astype(np.int64), height - 2)
    fc, fr = cols - c0, rows - r0
    f00, f01 = field[r0, c0], field[r0, c0 + 1]
    f10, f11 = field[r0 + 1, c0], field[r0 + 1, c0 + 1]
    bottom = f00 + fc * (f01 - f00)
    top = f10 + fc * (f11 - f10)
    value = bottom + fr * (top - bottom)
    d_col = (1.0 - fr) * (f01 - f00) + fr * (f11 - f10)
    d_row = top - bottom
    d_col = np.where(cols == raw_cols, d_col, 0.0)  # flat where clamped
    d_row = np.where(rows == raw_rows, d_row, 0.0)
    grad = np.stack([d_col * width / 2.0, d_row * height / 2.0], axis=-1)  # per unit x, y
    return value, grad


def _resample_with_headings(dense: np.ndarray, start_phi: float, goal_phi: float) -> np.ndarray:
    """HORIZON poses equally spaced in arclength; heading linear in arclength, shortest way round."""
    arc = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(dense, axis=0).T))])  # (P,)
    s = np.linspace(0.0, arc[-1], HORIZON)
    x = np.interp(s, arc, dense[:, 0])
    y = np.interp(s, arc, dense[:, 1])
    turn = wrap_angle(goal_phi - start_phi)
    phi = wrap_angle(start_phi + turn * s / arc[-1])
    return np.stack([x, y, phi], axis=-1)  # (HORIZON, 3)
