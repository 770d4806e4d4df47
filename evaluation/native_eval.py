"""The native-resolution evaluation: localization and plans on real maps at their own grids,
through the engine in-process, beside the classical native branch and bound; and its rows
as markdown.

Run by `python -m diffnav_eval.real_maps`; the worlds, poses and scans it runs on are in
diffnav_eval.native_maps.
"""

import time
from dataclasses import dataclass

import numpy as np
from diffnav_eval.native_maps import (
    BASIN_TOL,
    GOAL_TOL,
    RANGE_MAX,
    ROBOT_RADIUS,
    SCAN_ANGLES,
    NativeMap,
    engine_scan,
    native_poses,
    native_scans,
    plan_pairs,
    pose_ok,
)

from diffnav.metric_scan import metric_scan_points
from diffnav.path_repair import repair_path
from diffnav.scan_match import NativeMatcherConfig, NativeScanMatcher, seeded_match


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
    answer = engine.localize(map_id, engine_scan(ranges), num_samples, steps, seed=seed, return_samples=True)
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
            plan = engine.plan(map_id, engine_scan(ranges), Pose(*goal), num_samples, steps, seed=k)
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
