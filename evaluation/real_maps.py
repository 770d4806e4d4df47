"""Real nav2 maps through the map_server path: localization and planning on random free poses.

The map is loaded as map_server would (diffnav.maps.load_ros_yaml), the models see its
64 x 64 max-pooled raster (diffnav.maps.resample_to_raster), but the world they are judged
in is the full-resolution map: scans are cast on it (padded to the same centered square as
MapFrame, each cell split 2 x 2 so the padding is whole cells) and paths are checked
against its cells. Poses are drawn in the map's known free space (the image's free pixels,
not unknown ones), with clearance from every obstacle cell.
"""

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diffnav_eval.classical import ScanMatcher
from scipy import ndimage

from diffnav import metrics
from diffnav.constants import CELL
from diffnav.diffusion.posterior import RULES
from diffnav.diffusion.selection import path_collides_raster
from diffnav.footprint import ClearanceMap, repair_path
from diffnav.maps import MapFrame, OccupancyMap, load_ros_yaml, resample_to_raster
from diffnav.metric_scan import MetricScanModel, metric_scan_points
from diffnav.scan_match import NativeMatcherConfig, NativeScanMatcher, seeded_match
from diffnav.sim.lidar import add_range_noise, raycast

POSE_CLEARANCE = 2 * CELL  # as for the synthetic scenes: two model pixels from any obstacle


@dataclass
class RealMap:
    name: str
    occ_map: OccupancyMap
    frame: MapFrame
    raster: np.ndarray  # (64, 64) bool: what the models and the classical matcher see
    fine: np.ndarray  # (F, F) bool: the full-resolution map on the normalized square
    clearance: np.ndarray  # (F, F) normalized distance to the nearest obstacle, 0 off the known free space


def _known_free(yaml_path: Path, occ_map: OccupancyMap) -> np.ndarray:
    """Pixels map_server calls free (p < free_thresh), row 0 at the bottom.  # (H, W) bool"""
    import yaml
    from PIL import Image

    meta = yaml.safe_load(yaml_path.read_text())
    values = np.asarray(Image.open(yaml_path.parent / meta["image"]).convert("L"), dtype=np.float64)
    p = values / 255.0 if int(meta.get("negate", 0)) else (255.0 - values) / 255.0
    free = np.flipud(p < float(meta.get("free_thresh", 0.196)))
    if free.shape != occ_map.grid.shape:
        raise ValueError(f"{yaml_path}: image and map disagree in shape")
    return free & ~occ_map.grid


def _on_square(grid: np.ndarray) -> np.ndarray:
    """The grid centered on a square of side 2 * max(H, W), each cell split 2 x 2.  # (F, F)"""
    fine = np.kron(grid, np.ones((2, 2), dtype=grid.dtype))
    side = 2 * max(grid.shape)
    top, left = side - fine.shape[0], side - fine.shape[1]
    return np.pad(fine, ((top // 2, top - top // 2), (left // 2, left - left // 2)))


def load_real_map(yaml_path: Path) -> RealMap:
    yaml_path = Path(yaml_path)
    occ_map = load_ros_yaml(yaml_path)
    raster, frame = resample_to_raster(occ_map)
    fine = _on_square(occ_map.grid)
    free = _on_square(_known_free(yaml_path, occ_map))
    cell = 2.0 / fine.shape[0]
    clearance = np.where(free, ndimage.distance_transform_edt(~fine) * cell, 0.0)
    return RealMap(yaml_path.stem, occ_map, frame, raster, fine, clearance)


def sample_poses(real: RealMap, count: int, rng: np.random.Generator) -> np.ndarray:
    """Uniform poses in the known free space with clearance, heading uniform.  # (count, 3) normalized"""
    side = real.fine.shape[0]
    # Clearance is measured between cell centers: a pose anywhere in its cell and an obstacle
    # anywhere in its own need one cell diagonal more.
    cells = np.flatnonzero(real.clearance > POSE_CLEARANCE + np.sqrt(2.0) * 2.0 / side)
    if cells.size == 0:
        raise ValueError(f"map {real.name} has no free cell with clearance {POSE_CLEARANCE}")
    row, col = np.divmod(rng.choice(cells, size=count), side)
    cell = 2.0 / side
    x = -1.0 + (col + rng.random(count)) * cell
    y = -1.0 + (row + rng.random(count)) * cell
    return np.stack([x, y, np.pi - rng.random(count) * 2.0 * np.pi], axis=1)


def cast_scans(real: RealMap, poses: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Noisy normalized scans cast on the full-resolution map.  # (K, 3) -> (K, 64)"""
    return add_range_noise(raycast(real.fine, poses), rng)


def real_map_paths(maps_dir: Path) -> list[Path]:
    return sorted(Path(maps_dir).glob("*.yaml"))


def run_real_maps(
    localizer,
    joint,
    maps_dir: Path,
    count: int,
    rng: np.random.Generator,
    loc_steps: int = 10,
    plan_steps: int = 15,
    num_samples: int = 64,
) -> tuple[list[dict], list[dict]]:
    """Per map: localization (diffusion, with each selection rule, and classical) and planning
    success on `count` random poses; keys `diffusion_{rule}_loc_{tol}`, `classical_loc_{tol}`,
    `diffusion_{rule}_plan_success_0.05` and `diffusion_{rule}_plan_collision_free`.

    Returns the rows and one picture panel per map (its first pose, samples and plans).
    """
    rows, panels = [], []
    for yaml_path in real_map_paths(maps_dir):
        real = load_real_map(yaml_path)
        poses = sample_poses(real, count, rng)  # (K, 3)
        scans = cast_scans(real, poses, rng)  # (K, 64)
        rasters = np.broadcast_to(real.raster, (count,) + real.raster.shape)
        row = {
            "map": real.name,
            "size": f"{real.occ_map.width}x{real.occ_map.height}",
            "poses": count,
            "meters_per_model_pixel": 2 * real.frame.half_side / real.raster.shape[0],
        }
        panel = {"occ": real.raster, "pose": poses[0], "scan": scans[0], "title": real.name}
        if localizer is not None:
            loc = localizer.sample(rasters, scans, num_samples, loc_steps, rng)
            for rule in RULES:
                best = loc.best(rule)[:, 0]  # (K, 3)
                for tol in (0.02, 0.05):
                    ok = metrics.localization_ok(best, poses, tol)  # (K,)
                    row[f"diffusion_{rule}_loc_{tol}"] = float(ok.mean())
            panel["loc_samples"] = loc.poses[0, :, 0]
        matcher = ScanMatcher(real.raster)
        found = np.stack([matcher.match(s).pose for s in scans])
        for tol in (0.02, 0.05):
            row[f"classical_loc_{tol}"] = float(metrics.localization_ok(found, poses, tol).mean())
        if joint is not None:
            goals = sample_poses(real, count, rng)
            plans = [  # 8 poses per sampler call bounds the denoiser's batch
                joint.sample(rasters[sl], scans[sl], num_samples, plan_steps, rng, goals[sl])
                for sl in (slice(lo, lo + 8) for lo in range(0, count, 8))
            ]
            for rule in RULES:
                paths = np.concatenate([p.best(rule) for p in plans])  # (K, N, 3)
                free = ~path_collides_raster(paths, real.fine)  # against the full-resolution map
                ok = [
                    f
                    and metrics.well_formed(p)
                    and metrics.reaches_goal(p, g)
                    and bool(metrics.localization_ok(p[0], s, 0.05))
                    for f, p, g, s in zip(free, paths, goals, poses, strict=True)
                ]
                row[f"diffusion_{rule}_plan_success_0.05"] = float(np.mean(ok))
                row[f"diffusion_{rule}_plan_collision_free"] = float(free.mean())
            first = plans[0]
            panel |= {
                "samples": first.poses[0][first.valid[0]][:16],
                "path": first.best("kde")[0],
                "path_scan": first.best("scan")[0],
                "goal": goals[0],
            }
        rows.append(row)
        panels.append(panel)
    return rows, panels


# --- Native resolution: the maps' own grids, metric scans, the engine in-process ------------------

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
        maps.append(native_map(yaml_path.stem, occ, _known_free(yaml_path, occ)))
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


def _engine_scan(ranges: np.ndarray):
    from diffnav_server.engine import Scan

    return Scan(np.where(np.isfinite(ranges), ranges, np.nan), 0.0, 2.0 * np.pi / RAYS, RANGE_MAX)


@dataclass
class Located:
    """One scan localized every way, on the same samples; seconds per stage."""

    engine: np.ndarray  # (3,) the engine's answer (its default rule on the 64 x 64 raster)
    native_select: np.ndarray  # (3,) the sample of lowest native-resolution cost
    refined: np.ndarray  # (3,) the best of the refine_k lowest-cost samples refined at native resolution
    seeded: np.ndarray  # (3,) global branch and bound seeded with the refined samples, then refined
    samples: np.ndarray  # (S, 3) the engine's samples
    seconds: dict  # engine call; refinement alone; seeded_match (its own refinement included)


def locate(
    engine, map_id: str, nm: NativeMap, matcher, ranges, seed, num_samples, steps, refine_k
) -> Located:
    """Diffusion proposals through the engine, refined at native resolution, then the exact global
    branch and bound seeded with them (diffnav.scan_match.seeded_match)."""
    points = metric_scan_points(ranges, SCAN_ANGLES, RANGE_MAX)
    t0 = time.perf_counter()
    answer = engine.localize(map_id, _engine_scan(ranges), num_samples, steps, seed=seed, return_samples=True)
    t1 = time.perf_counter()
    samples = np.array([[p.x, p.y, p.theta] for p, _ in answer.samples])  # (S, 3)
    costs = nm.scan_model.cost(samples, points)
    refined, refined_cost = nm.scan_model.refine(samples[np.argsort(costs)[:refine_k]], points)
    t2 = time.perf_counter()
    seeded, _ = seeded_match(matcher, nm.scan_model, samples, ranges, SCAN_ANGLES, RANGE_MAX, refine_k)
    t3 = time.perf_counter()
    return Located(
        answer.pose.to_array(),
        samples[np.argmin(costs)],
        refined[np.argmin(refined_cost)],
        seeded,
        samples,
        {"engine": t1 - t0, "refine": t2 - t1, "seeded_bnb": t3 - t2},
    )


def localize_native(
    engine,
    maps: list[NativeMap],
    count: int,
    rng: np.random.Generator,
    num_samples: int = 256,
    steps: int = 10,
    refine_k: int = 24,
    heading_levels: int = 0,
    log=print,
) -> list[dict]:
    """Per map, on the same poses and scans: diffusion (`locate`: the engine's answer, the best
    sample by the native cost, the refined samples, the seeded branch and bound) and the classical
    anchor (the native branch and bound alone, and refined): the fraction within LOC_TOL, the
    fraction whose samples reach BASIN_TOL, and seconds per scan (p50 and max). `heading_levels`:
    the seeded search's heading blocks (NativeMatcherConfig); the classical anchor keeps 0."""
    rows = []
    for nm in maps:
        map_id = engine.put_map(nm.occ_map).map_id
        matcher = NativeScanMatcher(nm.occ_map, free=nm.free)
        seeded_matcher = NativeScanMatcher(
            nm.occ_map, NativeMatcherConfig(heading_levels=heading_levels), nm.free
        )
        poses = native_poses(nm, count, rng)  # (K, 3)
        scans = native_scans(nm, poses, rng)  # (K, R)
        hits = {
            k: [] for k in ("engine", "native_select", "refined", "seeded", "bnb", "bnb_refined", "basin")
        }
        secs = {k: [] for k in ("engine", "refine", "seeded_bnb", "bnb", "bnb_refine")}
        for k, (pose, ranges) in enumerate(zip(poses, scans, strict=True)):
            got = locate(engine, map_id, nm, seeded_matcher, ranges, k, num_samples, steps, refine_k)
            t0 = time.perf_counter()
            bnb = matcher.match(ranges, SCAN_ANGLES, RANGE_MAX)
            t1 = time.perf_counter()
            bnb_refined, _ = nm.scan_model.refine(
                bnb.pose[None], metric_scan_points(ranges, SCAN_ANGLES, RANGE_MAX)
            )
            t2 = time.perf_counter()
            for key in ("engine", "native_select", "refined", "seeded"):
                hits[key].append(pose_ok(getattr(got, key), pose))
            hits["bnb"].append(pose_ok(bnb.pose, pose))
            hits["bnb_refined"].append(pose_ok(bnb_refined[0], pose))
            hits["basin"].append(pose_ok(got.samples, pose, BASIN_TOL).any())
            for key, dt in (got.seconds | {"bnb": t1 - t0, "bnb_refine": t2 - t1}).items():
                secs[key].append(dt)
        row = {"map": nm.name, "size": f"{nm.occ_map.width}x{nm.occ_map.height}", "poses": count}
        row |= {f"{key}_ok": float(np.mean(v)) for key, v in hits.items()}
        total = np.add(secs["engine"], secs["seeded_bnb"])  # seeded_match refines the proposals itself
        row |= {f"{key}_s_p50": float(np.median(v)) for key, v in secs.items()}
        row |= {"seeded_total_s_p50": float(np.median(total)), "seeded_total_s_max": float(np.max(total))}
        row["bnb_total_s_p50"] = float(np.median(np.add(secs["bnb"], secs["bnb_refine"])))
        row["bnb_total_s_max"] = float(np.max(np.add(secs["bnb"], secs["bnb_refine"])))
        log(", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        rows.append(row)
    return rows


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


def plan_native(
    engine,
    maps: list[NativeMap],
    count: int,
    rng: np.random.Generator,
    num_samples: int = 64,
    steps: int = 5,
    loc_samples: int = 256,
    log=print,
) -> list[dict]:
    """Per map: plans between far-apart free poses (at least 40% of the diagonal of the known free
    space apart, the goal reachable by the robot) through the engine. Success = start within
    LOC_TOL, last pose within GOAL_TOL of the goal, no obstacle cell within ROBOT_RADIUS at the
    posted resolution; judged for the engine's path as it is, repaired on the posted grid
    (diffnav.footprint), and re-anchored on the `locate` start (seeded branch and bound) and repaired."""
    from diffnav_server.engine import Pose

    from diffnav.paths import reanchor

    rows = []
    for nm in maps:
        map_id = engine.put_map(nm.occ_map).map_id
        matcher = NativeScanMatcher(nm.occ_map, free=nm.free)
        pairs = plan_pairs(nm, count, rng)
        keys = ("start", "goal", "clear", "success", "success_repaired", "start_located", "success_located")
        stats = {k: [] for k in keys}
        secs = {k: [] for k in ("plan", "repair", "locate")}
        for k, (start, goal) in enumerate(pairs):
            ranges = native_scans(nm, start[None], rng)[0]
            t0 = time.perf_counter()
            plan = engine.plan(map_id, _engine_scan(ranges), Pose(*goal), num_samples, steps, seed=k)
            t1 = time.perf_counter()
            path = np.array([[p.x, p.y, p.theta] for p in plan.path])  # (N, 3)
            repaired, repaired_ok = repair_path(nm.clearance, path, ROBOT_RADIUS)
            t2 = time.perf_counter()
            got = locate(engine, map_id, nm, matcher, ranges, k, loc_samples, 10, 24)
            anchored, anchored_ok = repair_path(nm.clearance, reanchor(path, got.seeded), ROBOT_RADIUS)
            start_ok, goal_ok = (
                bool(pose_ok(path[0], start)),
                bool(np.hypot(*(path[-1, :2] - goal[:2])) <= GOAL_TOL),
            )
            clear = nm.clearance.path_clear(path, ROBOT_RADIUS)
            located_ok = bool(pose_ok(anchored[0], start))
            anchored_goal = bool(np.hypot(*(anchored[-1, :2] - goal[:2])) <= GOAL_TOL)
            for key, value in zip(
                keys,
                (
                    start_ok,
                    goal_ok,
                    clear,
                    start_ok and goal_ok and clear,
                    start_ok and goal_ok and repaired_ok,
                    located_ok,
                    located_ok and anchored_goal and anchored_ok,
                ),
                strict=True,
            ):
                stats[key].append(value)
            secs["plan"].append(t1 - t0)
            secs["repair"].append(t2 - t1)
            secs["locate"].append(got.seconds["engine"] + got.seconds["seeded_bnb"])
        row = {"map": nm.name, "plans": len(pairs)}
        row |= {key: float(np.mean(v)) if v else float("nan") for key, v in stats.items()}
        row |= {f"{key}_s_p50": float(np.median(v)) for key, v in secs.items()}
        row["repair_s_max"] = float(np.max(secs["repair"]))
        log(", ".join(f"{k}={v:.3f}" if isinstance(v, float) else f"{k}={v}" for k, v in row.items()))
        rows.append(row)
    return rows


def markdown(results: dict) -> str:
    """The localization and plan rows as markdown tables (fractions as %, seconds as ms)."""
    lines = []
    for part, rows in (("localize", results.get("localize")), ("plan", results.get("plan"))):
        if not rows:
            continue
        keys = [k for k in rows[0] if k not in ("map", "size")]
        lines += [f"### {part}", "", "| map | " + " | ".join(keys) + " |", "|---" * (len(keys) + 1) + "|"]
        for row in rows + [_mean_row(rows, keys)]:
            cells = [
                f"{1e3 * v:.0f}" if "_s_" in k else f"{100 * v:.0f}%" if isinstance(v, float) else str(v)
                for k, v in ((k, row[k]) for k in keys)
            ]
            lines.append(f"| {row['map']} | " + " | ".join(cells) + " |")
        lines.append("")
    return "\n".join(lines)


def _mean_row(rows: list[dict], keys: list[str]) -> dict:
    """Over maps: fractions averaged (each map weighs the same), counts summed, p50 times the median
    of the maps' p50s, max times the largest."""
    out = {"map": "**all**"}
    for k in keys:
        values = [r[k] for r in rows]
        if isinstance(values[0], int):
            out[k] = sum(values)
        elif "_s_" in k:
            out[k] = float(np.max(values) if k.endswith("_max") else np.median(values))
        else:
            out[k] = float(np.nanmean(values))
    return out


def main() -> None:
    """python -m diffnav_eval.real_maps --out FILE.json: the native-resolution evaluation."""
    import argparse
    import json
    import tempfile

    from diffnav_eval.cli import DEFAULT_MAPS_DIR
    from diffnav_server.engine import Engine

    parser = argparse.ArgumentParser(description=main.__doc__)
    parser.add_argument("--models-dir", type=Path, default=Path("models"))
    parser.add_argument("--maps-dir", type=Path, default=DEFAULT_MAPS_DIR)
    parser.add_argument("--poses", type=int, default=24)
    parser.add_argument("--plans", type=int, default=12)
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--parts", default="localize,plan")
    parser.add_argument("--maps", default="nav2,indoor", help="nav2 and/or indoor")
    parser.add_argument("--indoor-resolution", type=float, default=0.05)
    parser.add_argument(
        "--indoor-size", type=float, default=None, help="square indoor worlds of this side (m)"
    )
    parser.add_argument("--indoor-count", type=int, default=len(INDOOR_SEEDS))
    parser.add_argument("--heading-levels", type=int, default=0, help="the seeded search's heading blocks")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--out", type=Path, required=True)
    args = parser.parse_args()
    rng = np.random.default_rng(args.seed)
    size = None if args.indoor_size is None else (args.indoor_size, args.indoor_size)
    seeds = INDOOR_SEEDS[0] + np.arange(args.indoor_count)
    maps = (nav2_maps(args.maps_dir) if "nav2" in args.maps else []) + (
        indoor_maps(seeds, args.indoor_resolution, size) if "indoor" in args.maps else []
    )
    results: dict = {"args": {k: str(v) for k, v in vars(args).items()}}
    with tempfile.TemporaryDirectory() as data_dir:
        engine = Engine.from_dirs(args.models_dir, Path(data_dir), batching=False)
        if "localize" in args.parts:
            results["localize"] = localize_native(
                engine, maps, args.poses, rng, args.samples, heading_levels=args.heading_levels
            )
        if "plan" in args.parts:
            results["plan"] = plan_native(engine, maps, args.plans, rng)
        engine.close()
    args.out.write_text(json.dumps(results, indent=1))
    print(markdown(results))


if __name__ == "__main__":
    main()
