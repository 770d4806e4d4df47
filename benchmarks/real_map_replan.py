"""Replanning sessions on real maps, driven along their own answers: replan time and repairs.

Each session opens at a held-out pose of a vendored nav2 map or a held-out indoor world
(diffnav_eval.native_maps: 64 rays, range_max 12 m, 2 cm noise; start and goal >= 40% of the
known free space's diagonal apart) and a robot drives it: it moves `--speed` meters along the
returned path (heading toward a point `--speed` further), with 10% motion noise and a 1 cm floor,
reports the commanded motion as odometry and sends the scan cast at its true pose. Per map:
replan p50 / p90 (wall clock, in process), repairs per replan (diffnav.path_repair.repair_path
calls), the share of answers that say collision_free and whether each of them is clear at the
robot radius by the exact check (diffnav.footprint.ClearanceMap.path_clear), arrivals, replans to
arrive, the answers' start error against the true pose, and true trajectories that touched an
obstacle cell. The machine is shared: compare runs made one after the other.

    .venv/bin/python benchmarks/real_map_replan.py [--sessions 3] [--radius 0.15] [--speed 0.25]
        [--indoor 2] [--seed 7]
"""

import argparse
import tempfile
import time
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

MAPS = Path(__file__).resolve().parents[1] / "maps" / "nav2"


@dataclass
class Drive:
    """One session's figures."""

    replan_ms: list[float] = field(default_factory=list)
    free: list[bool] = field(default_factory=list)  # the answers' collision_free
    truthful: list[bool] = field(default_factory=list)  # collision_free implies clear at the radius
    start_error: list[float] = field(default_factory=list)  # meters, answer start vs true pose
    arrived: bool = False
    collided: bool = False  # the true trajectory touched an obstacle cell
    repairs: int = 0  # repair_path calls during the replans


def _path(answer) -> np.ndarray:
    return np.array([[p.x, p.y, p.theta] for p in answer.path])  # (N, 3)


def drive(engine, map_id, nm, start, goal, radius: float, speed: float, seed: int, repairs=(0,)) -> Drive:
    """One robot along its session's answers, to arrival or 4x the straight distance in replans;
    `repairs`: count_repairs' counter."""
    from diffnav_eval.native_maps import engine_scan, native_scans
    from diffnav_eval.robot_loop import pose_ahead
    from diffnav_server.engine import Odometry, Pose

    from diffnav.se2 import between, compose

    rng = np.random.default_rng(seed)
    true, out = np.asarray(start, np.float64), Drive()
    scan = engine_scan(native_scans(nm, true[None], rng)[0])
    sid, answer = engine.open_session(map_id, scan, Pose(*goal), seed=seed, robot_radius=radius)
    limit = int(4.0 * np.hypot(*(goal[:2] - start[:2])) / speed) + 20
    while not answer.arrived and len(out.replan_ms) < limit:
        path = _path(answer)
        command = between(path[0], pose_ahead(path, speed, speed))  # (3,) in the robot's frame
        noise = rng.normal(0.0, 1.0, 3) * (0.1 * np.abs(command) + [0.01, 0.01, 0.003])
        moved = compose(true, command + noise)
        out.collided |= not nm.clearance.path_clear(np.stack([true, moved]), 0.0)
        true = moved
        scan = engine_scan(native_scans(nm, true[None], rng)[0])
        t, before = time.perf_counter(), repairs[0]
        answer = engine.replan(sid, scan, Odometry(*command.tolist()))
        out.replan_ms.append(1e3 * (time.perf_counter() - t))
        out.repairs += repairs[0] - before
        out.free.append(answer.collision_free)
        out.truthful.append(not answer.collision_free or nm.clearance.path_clear(_path(answer), radius))
        out.start_error.append(float(np.hypot(answer.start.x - true[0], answer.start.y - true[1])))
    out.arrived = bool(answer.arrived)
    engine.close_session(sid)
    return out


def count_repairs() -> list[int]:
    """Count the engine's answers' diffnav.path_repair.repair_path calls on a blocked path: [calls]."""
    import diffnav_server.engine.answers as answers

    calls, repair = [0], answers.repair_path

    def counted(clearance, path, radius):
        out, ok = repair(clearance, path, radius)
        calls[0] += out is not path or not ok  # a clear path comes back as it is
        return out, ok

    answers.repair_path = counted
    return calls


def summary(name: str, drives: list[Drive]) -> str:
    ms = np.concatenate([d.replan_ms for d in drives])
    repairs = sum(d.repairs for d in drives)
    arrived = [len(d.replan_ms) for d in drives if d.arrived]
    steps = np.mean(arrived) if arrived else float("nan")
    return (
        f"{name:18s} replans {ms.size:4d}  p50 {np.median(ms):6.2f} ms  p90 {np.percentile(ms, 90):6.2f}  "
        f"repairs/replan {repairs / ms.size:.2f}  "
        f"free {np.mean(np.concatenate([d.free for d in drives])):.3f}  "
        f"truthful {np.mean(np.concatenate([d.truthful for d in drives])):.3f}  "
        f"arrived {len(arrived)}/{len(drives)} (replans {steps:.1f})  "
        f"start err p50 {np.median(np.concatenate([d.start_error for d in drives])):.3f} m  "
        f"collided {sum(d.collided for d in drives)}"
    )


def main() -> None:
    from diffnav_eval.native_maps import indoor_maps, nav2_maps, plan_pairs
    from diffnav_server.engine import Engine

    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--sessions", type=int, default=3, help="sessions per map")
    parser.add_argument("--radius", type=float, default=0.15, help="the sessions' robot_radius, meters")
    parser.add_argument("--speed", type=float, default=0.25, help="meters driven per replan")
    parser.add_argument("--indoor", type=int, default=2, help="held-out indoor worlds beside the nav2 maps")
    parser.add_argument("--seed", type=int, default=7)
    args = parser.parse_args()
    repairs = count_repairs()
    maps = nav2_maps(MAPS) + indoor_maps()[: args.indoor]
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(None, Path(data))
        try:
            for k, nm in enumerate(maps):
                map_id = engine.put_map(nm.occ_map).map_id
                pairs = plan_pairs(nm, args.sessions, np.random.default_rng([args.seed, k]))
                drives = [
                    drive(engine, map_id, nm, s, g, args.radius, args.speed, args.seed * 1000 + i, repairs)
                    for i, (s, g) in enumerate(pairs)
                ]
                print(summary(nm.name, drives), flush=True)
        finally:
            engine.close()


if __name__ == "__main__":
    main()
