"""Real nav2 maps through the map_server path: localization and planning on random free poses.

The map is loaded as map_server would (diffnav.maps.load_ros_yaml), the models see its
64 x 64 max-pooled raster (diffnav.maps.resample_to_raster), but the world they are judged
in is the full-resolution map: scans are cast on it (padded to the same centered square as
MapFrame, each cell split 2 x 2 so the padding is whole cells) and paths are checked
against its cells. Poses are drawn in the map's known free space (the image's free pixels,
not unknown ones), with clearance from every obstacle cell.

This is the report's section (diffnav_eval.evaluate), apart from the evaluation at the maps'
own resolution (diffnav_eval.native_maps, diffnav_eval.native_eval), which reuses its map files.
"""

from dataclasses import dataclass
from pathlib import Path

import numpy as np
from diffnav_eval.classical import ScanMatcher
from scipy import ndimage

from diffnav import metrics
from diffnav.constants import CELL
from diffnav.diffusion.posterior import RULES
from diffnav.diffusion.selection import path_collides_raster
from diffnav.maps import MapFrame, OccupancyMap, load_ros_yaml, resample_to_raster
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


def known_free(yaml_path: Path, occ_map: OccupancyMap) -> np.ndarray:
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
    free = _on_square(known_free(yaml_path, occ_map))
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
                    if (rule, tol) == ("posterior", 0.02):  # the default rule's answers, for calibration
                        row["posterior_right_0.02"] = ok.tolist()
            row["posterior_confidence"] = [c.modes.confidence for c in loc.choices["posterior"]]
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
