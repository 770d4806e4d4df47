"""Simulated 2D LIDAR on an occupancy raster, exactly as the wire contract defines a scan.

Range = distance from the robot's position to the entry point of the first occupied cell
along the ray, by exact grid traversal (Amanatides & Woo, 1987), vectorized over all rays
of all poses at once; a ray that leaves the map hits nothing (inf).
"""

import numpy as np

from diffnav.constants import RAY_ANGLES

RANGE_NOISE_STD = 0.01  # default Gaussian range noise in normalized units (a third of a pixel)
_FREE, _HIT, _OUTSIDE = 0, 1, 2  # cell codes of the padded raster
_TINY = 1e-300  # stands in for a zero direction component


def raycast(
    occ: np.ndarray, poses: np.ndarray, angles: np.ndarray | None = None, map_index: np.ndarray | None = None
) -> np.ndarray:
    """Ranges of the rays `angles` (relative to each pose's heading) cast from `poses`.

    occ: (H, W) shared by all poses, or (M, H, W); a pose uses raster `map_index[b]`
    (default: b when M equals the number of poses, else 0 for a single raster).
    poses: (3,) or (B, 3) in the normalized frame. Returns (R,) or (B, R), inf = no hit.
    """
    occ = np.asarray(occ)
    if occ.ndim == 2:
        occ = occ[None]
    if occ.ndim != 3:
        raise ValueError(f"occ must be (H, W) or (M, H, W), got shape {occ.shape}")
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape[-1:] != (3,) or poses.ndim > 2:
        raise ValueError(f"poses must be (3,) or (B, 3), got shape {poses.shape}")
    if not np.isfinite(poses).all():
        raise ValueError("poses must be finite")
    flat_poses = poses.reshape(-1, 3)  # (B, 3)
    num_maps, height, width = occ.shape
    num_poses = len(flat_poses)
    if map_index is None:
        if num_maps not in (1, num_poses):
            raise ValueError(f"{num_maps} rasters for {num_poses} poses: pass map_index")
        map_index = np.zeros(num_poses, np.int64) if num_maps == 1 else np.arange(num_poses)
    map_index = np.asarray(map_index, dtype=np.int64).reshape(num_poses)
    if map_index.size and (map_index.min() < 0 or map_index.max() >= num_maps):
        raise ValueError(f"map_index out of range for {num_maps} rasters")
    angles = np.asarray(RAY_ANGLES if angles is None else angles, dtype=np.float64)
    ranges = _traverse(occ, flat_poses, angles, map_index)  # (B, R)
    return ranges.reshape(poses.shape[:-1] + angles.shape)


def _traverse(occ: np.ndarray, poses: np.ndarray, angles: np.ndarray, map_index: np.ndarray) -> np.ndarray:
    """Vectorized Amanatides-Woo traversal; t is the normalized distance along the ray."""
    num_maps, height, width = occ.shape
    cell_x, cell_y = 2.0 / width, 2.0 / height
    # Pad with an "outside" border so one lookup tells free / hit / left the map.
    padded = np.pad(occ.astype(bool).astype(np.uint8), ((0, 0), (1, 1), (1, 1)), constant_values=_OUTSIDE)
    padded = padded.reshape(-1)
    row_stride = width + 2

    num_rays = angles.size
    theta = poses[:, 2:3] + angles.reshape(1, -1)  # (B, R)
    dx, dy = np.cos(theta).ravel(), np.sin(theta).ravel()  # (B*R,)
    x0 = np.repeat(poses[:, 0], num_rays)
    y0 = np.repeat(poses[:, 1], num_rays)
    base = np.repeat(map_index * (height + 2) * row_stride, num_rays)

    # Exactly axis-aligned rays get a tiny slope so the divisions below stay finite.
    dx = np.where(dx == 0.0, _TINY, dx)
    dy = np.where(dy == 0.0, _TINY, dy)
    # Rays from a robot outside the square start where they enter it (slab method).
    tx1, tx2 = (-1.0 - x0) / dx, (1.0 - x0) / dx
    ty1, ty2 = (-1.0 - y0) / dy, (1.0 - y0) / dy
    t_enter = np.maximum(np.maximum(np.minimum(tx1, tx2), np.minimum(ty1, ty2)), 0.0)
    t_exit = np.minimum(np.maximum(tx1, tx2), np.maximum(ty1, ty2))
    ranges = np.full(dx.size, np.inf)
    enters = t_enter < t_exit
    t_start = np.where(enters, t_enter, 0.0)
    col = np.clip(np.floor((x0 + t_start * dx + 1.0) / cell_x), 0, width - 1).astype(np.int64)
    row = np.clip(np.floor((y0 + t_start * dy + 1.0) / cell_y), 0, height - 1).astype(np.int64)

    t_delta_x = np.abs(cell_x / dx)
    t_delta_y = np.abs(cell_y / dy)
    t_max_x = (-1.0 + (col + (dx > 0)) * cell_x - x0) / dx  # distance to the next vertical grid line
    t_max_y = (-1.0 + (row + (dy > 0)) * cell_y - y0) / dy
    step_x = np.where(dx > 0, 1, -1)
    step_y = np.where(dy > 0, row_stride, -row_stride)
    flat = base + (row + 1) * row_stride + (col + 1)

    # The start cell: occupied -> the ray stops where it starts.
    start_hit = enters & (padded[flat] == _HIT)
    ranges[start_hit] = t_start[start_hit]
    ray = np.flatnonzero(enters & ~start_hit)
    flat, t_max_x, t_max_y = flat[ray], t_max_x[ray], t_max_y[ray]
    t_delta_x, t_delta_y, step_x, step_y = t_delta_x[ray], t_delta_y[ray], step_x[ray], step_y[ray]

    while ray.size:
        along_x = t_max_x < t_max_y
        t = np.minimum(t_max_x, t_max_y)  # entry distance of the next cell
        flat += np.where(along_x, step_x, step_y)
        np.add(t_max_x, t_delta_x, out=t_max_x, where=along_x)
        np.add(t_max_y, t_delta_y, out=t_max_y, where=~along_x)
        code = padded[flat]
        done = code != _FREE
        if done.any():
            hit = code == _HIT
            ranges[ray[hit]] = t[hit]
            keep = ~done
            ray, flat, t_max_x, t_max_y = ray[keep], flat[keep], t_max_x[keep], t_max_y[keep]
            t_delta_x, t_delta_y = t_delta_x[keep], t_delta_y[keep]
            step_x, step_y = step_x[keep], step_y[keep]
    return ranges.reshape(-1, num_rays)


def add_range_noise(ranges: np.ndarray, rng: np.random.Generator, std: float = RANGE_NOISE_STD) -> np.ndarray:
    """Gaussian range noise, clipped at zero; rays without a hit stay inf."""
    ranges = np.asarray(ranges, dtype=np.float64)
    noisy = np.maximum(ranges + rng.normal(0.0, std, size=ranges.shape), 0.0)
    return np.where(np.isinf(ranges), np.inf, noisy)


def raycast_metric(occ_map, poses: np.ndarray, angles: np.ndarray | None = None) -> np.ndarray:
    """Exact ranges (meters, inf = no hit) on a metric OccupancyMap of any shape, by the same traversal.

    The grid is padded with free cells to a square of max(W, H) cells (outside the map is free
    space) and the poses are mapped onto it.  # poses (B, 3) map frame -> (B, R)
    """
    grid = occ_map.grid
    side = max(grid.shape)
    square = np.zeros((side, side), bool)
    square[: grid.shape[0], : grid.shape[1]] = grid
    scale = side * occ_map.resolution / 2.0  # meters per normalized unit
    poses = np.array(poses, dtype=np.float64)
    poses[..., 0] = (poses[..., 0] - occ_map.origin_x) / scale - 1.0
    poses[..., 1] = (poses[..., 1] - occ_map.origin_y) / scale - 1.0
    return raycast(square, poses, angles) * scale


def lidar_returns(
    ranges: np.ndarray,
    rng: np.random.Generator,
    range_max: float = np.inf,
    noise_std: float = 0.0,
    drop_prob: float = 0.0,
) -> np.ndarray:
    """What a real scanner reports for exact ranges: Gaussian range noise (clipped at zero),
    each return dropped with probability `drop_prob` (glass, black or grazing surfaces), and
    no return at or beyond `range_max`; no return is inf.  # (..., R) -> (..., R)"""
    ranges = np.asarray(ranges, dtype=np.float64)
    noisy = np.maximum(ranges + rng.normal(0.0, noise_std, size=ranges.shape), 0.0)
    lost = ~np.isfinite(ranges) | (noisy >= range_max) | (rng.random(ranges.shape) < drop_prob)
    return np.where(lost, np.inf, noisy)
