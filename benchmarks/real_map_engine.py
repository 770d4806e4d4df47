"""The engine's own answers on real maps: raster only, session 7's posted-map stage (samples
refined at native resolution), the bounded search (diffnav.scan_search, the default), and the
classical native branch and bound (diffnav.scan_match, given the known free cells) beside them.

Held-out poses on the vendored nav2 maps and held-out indoor worlds (diffnav_eval.native_maps: 64
rays, range_max 12 m, 2 cm noise) through the in-process engine; right = within 0.5 m and 10
degrees. Localize also reports whether the answer lies in modes[0] and how often an answer of
confidence >= 0.9 is right; plans (robot_radius 0.15 m, start and goal >= 40% of the diagonal
apart) succeed when the start is right, the last pose within 0.25 m of the goal and the path
clear of every obstacle cell by the radius (diffnav.footprint, exact). Times are wall clock and
this process's CPU time per call (the machine is shared: CPU time is the steadier figure).
`--big`: two 30 m x 30 m indoor worlds at 0.02 m (the issue's timing target). Tune on another
`--seed` than the reported 5.

    .venv/bin/python benchmarks/real_map_engine.py [--poses 6] [--plans 0] [--big] [--seed 5]
        [--pipelines "raster only,session 7 (refine),search,classical"]
"""

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

PIPELINES = {"raster only": (1e9, False), "session 7 (refine)": (2.0, False), "search": (2.0, True)}


def _times(wall, cpu) -> str:
    wall, cpu = 1e3 * np.array(wall), 1e3 * np.array(cpu)
    return (
        f"p50 {np.median(wall):.0f} ms (cpu {np.median(cpu):.0f}), p90 {np.percentile(wall, 90):.0f}, "
        f"p99 {np.percentile(wall, 99):.0f}, max {wall.max():.0f} (cpu {cpu.max():.0f})"
    )


def _by_family(ok, family) -> str:
    ok, family = np.array(ok), np.array(family)
    return ", ".join(f"{f} {ok[family == f].mean():.3f}" for f in dict.fromkeys(family))


def classical(maps, args, native_maps) -> None:
    """diffnav.scan_match.NativeScanMatcher (+ native refinement) on the same poses and scans."""
    from diffnav.metric_scan import metric_scan_points
    from diffnav.scan_match import NativeScanMatcher

    rng = np.random.default_rng(args.seed)
    right, wall, cpu, family = [], [], [], []
    for nm in maps:
        matcher = NativeScanMatcher(nm.occ_map, free=nm.free)
        poses = native_maps.native_poses(nm, args.poses, rng)
        scans = native_maps.native_scans(nm, poses, rng)
        for pose, ranges in zip(poses, scans, strict=True):
            t, c = time.perf_counter(), time.process_time()
            found = matcher.match(ranges, native_maps.SCAN_ANGLES, native_maps.RANGE_MAX)
            points = metric_scan_points(ranges, native_maps.SCAN_ANGLES, native_maps.RANGE_MAX)
            est, _ = nm.scan_model.refine(found.pose[None], points)
            wall.append(time.perf_counter() - t), cpu.append(time.process_time() - c)
            right.append(bool(native_maps.pose_ok(est[0], pose)))
            family.append(nm.name.split("-")[0] if nm.name.startswith("indoor") else "nav2")
    print(
        f"classical: {np.mean(right):.3f} of {len(right)} within 0.5 m / 10 deg "
        f"({_by_family(right, family)}); "
        f"localize {_times(wall, cpu)}",
        flush=True,
    )


def localize(engine, maps, args, native_maps) -> None:
    rng = np.random.default_rng(args.seed)
    right, wall, cpu, in_mode, sure, family = [], [], [], [], [], []
    for nm in maps:
        map_id = engine.put_map(nm.occ_map).map_id
        poses = native_maps.native_poses(nm, args.poses, rng)
        scans = native_maps.native_scans(nm, poses, rng)
        engine.localize(map_id, native_maps.engine_scan(scans[0]), args.samples, 10, seed=0)  # caches
        for k, (pose, ranges) in enumerate(zip(poses, scans, strict=True)):
            t, c = time.perf_counter(), time.process_time()
            answer = engine.localize(map_id, native_maps.engine_scan(ranges), args.samples, 10, seed=k)
            wall.append(time.perf_counter() - t), cpu.append(time.process_time() - c)
            est = answer.pose.to_array()
            right.append(bool(native_maps.pose_ok(est, pose)))
            first = answer.modes[0].pose
            in_mode.append(bool(native_maps.pose_ok(est, [first.x, first.y, first.theta], (1.5, 0.6))))
            sure.append(answer.confidence >= 0.9)
            family.append(nm.name.split("-")[0] if nm.name.startswith("indoor") else "nav2")
    right, sure = np.array(right), np.array(sure)
    print(
        f"  localize: {right.mean():.3f} of {len(right)} within 0.5 m / 10 deg "
        f"({_by_family(right, family)}); "
        f"{_times(wall, cpu)}; answer near modes[0] {np.mean(in_mode):.3f}; confidence >= 0.9: "
        f"{sure.mean():.3f} of answers, right {right[sure].mean() if sure.any() else float('nan'):.3f}",
        flush=True,
    )


def plan(engine, maps, args, native_maps) -> None:
    from diffnav_server.engine import Pose

    rng = np.random.default_rng(args.seed + 1000)
    radius = native_maps.ROBOT_RADIUS
    keys = ("start", "goal", "clear", "flag_true", "success")
    stats, wall, cpu, family = {k: [] for k in keys}, [], [], []
    for nm in maps:
        map_id = engine.put_map(nm.occ_map).map_id
        for k, (start, goal) in enumerate(native_maps.plan_pairs(nm, args.plans, rng)):
            scan = native_maps.engine_scan(native_maps.native_scans(nm, start[None], rng)[0])
            t, c = time.perf_counter(), time.process_time()
            answer = engine.plan(map_id, scan, Pose(*goal), 64, 5, k, robot_radius=radius)
            wall.append(time.perf_counter() - t), cpu.append(time.process_time() - c)
            path = np.array([p.to_array() for p in answer.path])  # (N, 3)
            clear = nm.clearance.path_clear(path, radius)
            start_ok = bool(native_maps.pose_ok(path[0], start))
            goal_ok = bool(np.hypot(*(path[-1, :2] - goal[:2])) <= native_maps.GOAL_TOL)
            for key, value in zip(
                keys,
                (start_ok, goal_ok, clear, answer.collision_free == clear, start_ok and goal_ok and clear),
                strict=True,
            ):
                stats[key].append(value)
            family.append(nm.name.split("-")[0] if nm.name.startswith("indoor") else "nav2")
    print(
        f"  plan: success {np.mean(stats['success']):.3f} of {len(wall)} "
        f"({_by_family(stats['success'], family)}); "
        + ", ".join(f"{k} {np.mean(v):.3f}" for k, v in stats.items() if k != "success")
        + f"; {_times(wall, cpu)}",
        flush=True,
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--poses", type=int, default=6, help="localizations per map (0: none)")
    parser.add_argument("--plans", type=int, default=0, help="plans per map")
    parser.add_argument("--samples", type=int, default=256)
    parser.add_argument("--seed", type=int, default=5)
    parser.add_argument("--big", action="store_true", help="30 m worlds at 0.02 m (seeds 900010-900011)")
    parser.add_argument("--pipelines", default=",".join(PIPELINES))
    args = parser.parse_args()
    import diffnav_server.engine.answers as answers
    from diffnav_eval import native_maps
    from diffnav_eval.cli import DEFAULT_MAPS_DIR
    from diffnav_server.engine import Engine

    if args.big:
        maps = native_maps.indoor_maps(seeds=(900010, 900011), resolution=0.02, size=(30.0, 30.0))
    else:
        maps = native_maps.nav2_maps(DEFAULT_MAPS_DIR) + native_maps.indoor_maps()
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(None, Path(data))
        for label in args.pipelines.split(","):
            if label == "classical":
                if args.poses:
                    classical(maps, args, native_maps)
                continue
            answers.NATIVE_FACTOR, answers.NATIVE_SEARCH = PIPELINES[label]
            print(f"{label}:", flush=True)
            if args.poses:
                localize(engine, maps, args, native_maps)
            if args.plans:
                plan(engine, maps, args, native_maps)
        engine.close()


if __name__ == "__main__":
    main()
