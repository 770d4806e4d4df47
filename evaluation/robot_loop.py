"""Robots driving their own replanning sessions through the engine, as a robot process would.

Unlike the paper's closed loop (diffnav_eval.closed_loop: one pixel per tick along the first
segment, the graphs called directly), each robot here holds a session of the server's own
engine (diffnav_server.engine: progress-aware warm starts, tracking, relocalization,
arrival) and follows each returned path with a short lookahead:

- the robot believes it stands at the answer's start; it commands the motion to the path's
  point `speed` cells ahead along the path, heading toward a point `lookahead` cells further;
- its true pose moves by that command plus motion noise (a share of the motion, and a floor);
  the odometry it reports is the command (what its wheels were told);
- its next scan is cast on the true world (the raster) from the true pose, with range noise;
- when the session says `arrived` it drives the answer's short path onto the goal and stops;
  or it gives up after max_replans.

A run succeeds when the session says arrived, the true pose is within the goal tolerance
(2% of the map side) and the true trajectory never intruded into an obstacle (the paper's
half-pixel rule). Many robots run at once, in threads, so their replans group as a fleet's do.
The map is the scene's raster posted at one cell = CELL: metric and normalized frames agree.
"""

import tempfile
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from diffnav import metrics
from diffnav.constants import CELL
from diffnav.maps import OccupancyMap
from diffnav.paths import arclength
from diffnav.se2 import between, compose
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.scenario import Scenario

SPEEDS = (0.25, 1.0, 2.0, 3.0)  # cells per replan
GOAL_TOLERANCE = metrics.GOAL_TOL * metrics.MAP_WIDTH  # 2% of the map side: the sessions' default


@dataclass(frozen=True)
class RobotConfig:
    speed: float = 1.0  # cells of motion commanded per replan
    lookahead: float = 2.0  # cells beyond the commanded point that the heading aims at
    motion_noise: float = 0.1  # std of the executed motion, as a share of the commanded one
    motion_floor: float = 0.05  # cells (and 0.01 rad per cell): std added to every motion
    num_samples: int = 64  # of the opening plan (and relocalizations)
    steps: int = 5  # of the opening plan
    max_factor: float = 3.0  # max_replans = max_factor * expert length / speed + 30
    localization_tolerance: float = 0.05  # the opening plan localized the robot within this


@dataclass
class RobotRun:
    true: np.ndarray  # (T, 3) true poses, start first
    estimate: np.ndarray  # (T, 3) the session's start pose after each answer
    first_path: np.ndarray  # (N, 3) the opening plan
    localized: bool  # the opening plan's start within localization_tolerance
    arrived: bool  # the session said arrived
    goal_distance: float  # of the true pose at the end
    collided: bool
    replans: int
    relocalizations: int
    latency_ms: list[float] = field(default_factory=list)  # engine time per replan

    @property
    def success(self) -> bool:
        """Arrived, truly within the goal tolerance, without touching an obstacle."""
        return self.arrived and self.goal_distance <= GOAL_TOLERANCE and not self.collided

    @property
    def false_arrival(self) -> bool:
        """The session said arrived with the robot truly farther than twice the tolerance."""
        return self.arrived and self.goal_distance > 2 * GOAL_TOLERANCE


def _scan(scenario: Scenario, pose: np.ndarray, rng: np.random.Generator):
    from diffnav_server.engine import Scan

    ranges = add_range_noise(raycast(scenario.occupancy, pose), rng)  # (R,), inf = no hit
    return Scan(np.where(np.isfinite(ranges), ranges, np.nan))


def pose_ahead(path: np.ndarray, ahead: float, lookahead: float) -> np.ndarray:
    """The pose `ahead` along the path from its start (clamped to its end), heading toward
    `lookahead` beyond: where a robot following the path is sent next.  # (N, 3) -> (3,)"""
    s = arclength(path)
    ahead = min(ahead, s[-1])
    aim = min(ahead + lookahead, s[-1])
    x, y = np.interp(ahead, s, path[:, 0]), np.interp(ahead, s, path[:, 1])
    ax, ay = np.interp(aim, s, path[:, 0]), np.interp(aim, s, path[:, 1])
    heading = np.arctan2(ay - y, ax - x) if np.hypot(ax - x, ay - y) > 1e-9 else path[-1, 2]
    return np.array([x, y, heading])


def drive(engine, map_id: str, scenario: Scenario, config: RobotConfig, seed: int) -> RobotRun:
    """One robot, one session, to arrival or max_replans."""
    from diffnav_server.engine import Odometry, Pose

    rng = np.random.default_rng(seed)
    true = scenario.start.astype(np.float64)
    goal = Pose(*scenario.goal.tolist())
    sid, opening = engine.open_session(
        map_id, _scan(scenario, true, rng), goal, config.num_samples, config.steps, seed=seed
    )
    path = np.array([[p.x, p.y, p.theta] for p in opening.path])
    first, arrived = path, bool(opening.arrived)
    localized = bool(metrics.localization_ok(path[0], true, config.localization_tolerance))
    trues, estimates, latency, relocalizations, collided = [true], [path[0]], [], 0, False
    limit = int(config.max_factor * metrics.path_length(scenario.path) / (config.speed * CELL)) + 30
    replans = 0
    while not arrived and replans < limit:
        target = pose_ahead(path, config.speed * CELL, config.lookahead * CELL)
        command = between(path[0], target)  # (3,) in the robot's frame
        size = np.hypot(command[0], command[1])
        std = config.motion_noise * np.abs(command) + config.motion_floor * CELL * np.array([1, 1, 0.32])
        executed = command + rng.normal(0.0, 1.0, 3) * std * (1.0 if size > 0 else 0.0)
        moved = compose(true, executed)
        collided |= metrics.collides(scenario.world, np.stack([true, moved]))
        true = moved
        answer = engine.replan(sid, _scan(scenario, true, rng), Odometry(*command.tolist()))
        replans += 1
        relocalizations += int(answer.relocalized)
        latency.append(answer.timing_ms["total"])
        path = np.array([[p.x, p.y, p.theta] for p in answer.path])
        arrived = bool(answer.arrived)
        trues.append(true)
        estimates.append(path[0])
    if arrived:  # the last, short path onto the goal, driven open loop
        true = compose(true, between(path[0], path[-1]))
        trues.append(true)
    engine.close_session(sid)
    distance = float(np.hypot(*(true[:2] - scenario.goal[:2])))
    return RobotRun(
        np.array(trues),
        np.array(estimates),
        first,
        localized,
        arrived,
        distance,
        collided,
        replans,
        relocalizations,
        latency,
    )


def run_robots(
    models_dir: Path | None, scenarios: list[Scenario], config: RobotConfig, seed: int = 0, workers: int = 16
) -> list[RobotRun]:
    """Every scenario driven by its own robot, `workers` at once, on one in-process engine."""
    from diffnav_server.engine import Engine

    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(models_dir, Path(data))
        try:
            ids = [
                engine.put_map(OccupancyMap(s.occupancy.astype(bool), CELL, -1.0, -1.0)).map_id
                for s in scenarios
            ]
            with ThreadPoolExecutor(workers) as pool:
                return list(
                    pool.map(
                        lambda i: drive(engine, ids[i], scenarios[i], config, seed * 100_003 + i),
                        range(len(scenarios)),
                    )
                )
        finally:
            engine.close()


def summarize(runs: list[RobotRun], seconds: float) -> dict:
    localized = [r for r in runs if r.localized]
    latency = np.concatenate([r.latency_ms for r in runs if r.latency_ms] or [np.zeros(0)])
    return {
        "runs": len(runs),
        "success": float(np.mean([r.success for r in runs])),
        "localized": len(localized),
        "success_localized": float(np.mean([r.success for r in localized])) if localized else float("nan"),
        "collided": int(sum(r.collided for r in runs)),
        "false_arrivals": int(sum(r.false_arrival for r in runs)),
        "replans": int(sum(r.replans for r in runs)),
        "relocalizations": int(sum(r.relocalizations for r in runs)),
        "replan_p50_ms": float(np.median(latency)) if latency.size else float("nan"),
        "replan_p99_ms": float(np.percentile(latency, 99)) if latency.size else float("nan"),
        "seconds": seconds,
    }


def run_robot_loop(
    models_dir: Path | None,
    tests: dict[str, list[Scenario]],
    speeds: tuple[float, ...] = SPEEDS,
    config: RobotConfig = RobotConfig(),
    seed: int = 0,
    log=print,
) -> tuple[dict, list[dict]]:
    """{family: {speed: summary}} and picture panels (the first two runs of each family at 1 cell)."""
    from dataclasses import replace

    results, panels = {}, []
    for kind, scenarios in tests.items():
        results[kind] = {}
        for speed in speeds:
            t0 = time.perf_counter()
            runs = run_robots(models_dir, scenarios, replace(config, speed=speed), seed)
            results[kind][str(speed)] = summarize(runs, time.perf_counter() - t0)
            log(f"robots {kind} @ {speed} cells/replan: {results[kind][str(speed)]}")
            if speed == 1.0:
                panels += [
                    {
                        "occ": s.occupancy,
                        "trace": r.true,
                        "estimate": r.estimate,
                        "first_path": r.first_path,
                        "goal": s.goal,
                        "title": f"{kind} #{i}: {'success' if r.success else 'failure'}",
                    }
                    for i, (s, r) in enumerate(zip(scenarios[:2], runs[:2], strict=True))
                ]
    return results, panels
