"""Real maps at their own resolution, as the server is sent them: the worlds (the vendored nav2
maps, held-out indoor worlds), poses in their known free space, metric scans cast on their
grids, and the rule a localization is judged right by.

Shared by the native-resolution evaluation (diffnav_eval.native_eval) and the benchmarks on
real maps (benchmarks/real_map_engine.py, benchmarks/bench_scan_match.py).
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diffnav_eval.raster_real_maps import known_free, real_map_paths
from scipy import ndimage

from diffnav.footprint import ClearanceMap
from diffnav.maps import OccupancyMap, load_ros_yaml
from diffnav.metric_scan import MetricScanModel

RAYS = 64
RANGE_MAX = 12.0  # meters
RANGE_NOISE = 0.02  # meters
LOC_TOL = (0.5, np.radians(10.0))  # a localization is right within 0.5 m and 10 degrees
BASIN_TOL = (1.0, np.radians(30.0))  # a local matcher converges from here (the calibration note's basin)
ROBOT_RADIUS = 0.15  # meters: plans keep this clear of every obstacle cell
GOAL_TOL = 0.25  # meters: a plan reaches its goal when its last pose is this close
POSE_MARGIN = 0.25  # meters: random poses keep this from every obstacle cell
INDOOR_SEEDS = tuple(range(900_000, 900_004))  # held out: training draws its worlds from other seeds


@dataclass
class NativeMap:
    """A map as the server is sent it, and what is judged on its own grid."""

    name: str
    occ_map: OccupancyMap
    free: np.ndarray  # (H, W) bool: known free cells (where a robot may be)
    clearance: ClearanceMap
    scan_model: MetricScanModel


def native_map(name: str, occ_map: OccupancyMap, free: np.ndarray) -> NativeMap:
    return NativeMap(name, occ_map, free, ClearanceMap(occ_map), MetricScanModel(occ_map))


def nav2_maps(maps_dir: Path) -> list[NativeMap]:
    maps = []
    for yaml_path in real_map_paths(maps_dir):
        occ = load_ros_yaml(yaml_path)
        maps.append(native_map(yaml_path.stem, occ, known_free(yaml_path, occ)))
    return maps


def indoor_maps(seeds=INDOOR_SEEDS, resolution: float = 0.05, size=None) -> list[NativeMap]:
    """Held-out indoor worlds (`size` (w, h) meters: fixed, else drawn)."""
    from diffnav.sim.indoor import sample_indoor

    maps = []
    for seed in seeds:
        indoor = sample_indoor(np.random.default_rng(seed), resolution, size)
        maps.append(native_map(f"indoor-{seed}", indoor.occ_map, indoor.free))
    return maps


def native_poses(nm: NativeMap, count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform poses in known free space, POSE_MARGIN from every obstacle cell's square.  # (count, 3)"""
    m = nm.occ_map
    ok = nm.free & (nm.clearance.edt >= POSE_MARGIN + np.sqrt(2.0) * m.resolution)  # anywhere in the cell
    cells = np.flatnonzero(ok)
    row, col = np.divmod(rng.choice(cells, size=count), m.width)
    x = m.origin_x + (col + rng.random(count)) * m.resolution
    y = m.origin_y + (row + rng.random(count)) * m.resolution
    return np.stack([x, y, rng.uniform(-np.pi, np.pi, count)], axis=1)


def native_scans(nm: NativeMap, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """64-ray scans with range_max 12 m and 2 cm noise; inf = no return.  # (K, 3) -> (K, 64)"""
    from diffnav.sim.lidar import lidar_returns, raycast_metric

    return lidar_returns(raycast_metric(nm.occ_map, poses, SCAN_ANGLES), rng, RANGE_MAX, RANGE_NOISE)


SCAN_ANGLES = np.arange(RAYS) * (2.0 * np.pi / RAYS)


def pose_ok(est: np.ndarray, true: np.ndarray, tol=LOC_TOL) -> np.ndarray:
    """Within tol[0] meters and tol[1] radians.  # (..., 3), (..., 3) -> (...)"""
    est, true = np.asarray(est, np.float64), np.asarray(true, np.float64)
    dist = np.hypot(est[..., 0] - true[..., 0], est[..., 1] - true[..., 1])
    turn = np.abs(np.angle(np.exp(1j * (est[..., 2] - true[..., 2]))))
    return (dist <= tol[0]) & (turn <= tol[1])


def engine_scan(ranges: np.ndarray):
    from diffnav_server.engine import Scan

    return Scan(np.where(np.isfinite(ranges), ranges, np.nan), 0.0, 2.0 * np.pi / RAYS, RANGE_MAX)


def plan_pairs(nm: NativeMap, count: int, rng: np.random.Generator) -> list[tuple[np.ndarray, np.ndarray]]:
    """Up to `count` (start (3,), goal (3,)) pairs of free poses at least 40% of the diagonal of the
    known free space apart, the goal reachable from the start at ROBOT_RADIUS."""
    reachable = nm.clearance.traversable(ROBOT_RADIUS) & nm.free
    labels, _ = ndimage.label(reachable, structure=np.ones((3, 3)))
    known = np.argwhere(nm.free)
    diagonal = np.hypot(*(known.max(axis=0) - known.min(axis=0))) * nm.occ_map.resolution
    pairs = []
    for start in native_poses(nm, 4 * count, rng):
        goals = native_poses(nm, 64, rng)
        region = labels[nm.clearance.cell_of(start[:2])]
        far = np.hypot(*(goals[:, :2] - start[:2]).T) >= 0.4 * diagonal
        pick = np.flatnonzero(far & (labels[nm.clearance.cell_of(goals[:, :2])] == region) & (region > 0))
        if pick.size:
            pairs.append((start, goals[pick[0]]))
        if len(pairs) == count:
            break
    return pairs
