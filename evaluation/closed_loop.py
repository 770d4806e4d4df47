"""Closed-loop navigation with warm-started replanning (the paper's "Closed loop control").

The system is dx = u dt + S dB_t on (x, y, phi), with S read literally as the paper writes
it: S = diag(sigma_xy^2, sigma_xy^2, sigma_phi^2) multiplies the Brownian motion, with
sigma_xy^2 = 0.1 and sigma_phi^2 = 0.05. The paper gives neither the time step nor the speed;
ours: a control step lasts dt = 1 / (HORIZON - 1) and the per-step noise has standard deviation
S * sqrt(dt) (0.018 in x and y, about half a pixel; 0.009 rad in phi). The control is the
finite difference of the plan's first two poses, in the map frame, at a constant speed: the
plan's poses are evenly spaced in arclength, so the time between them is their spacing over
the speed, and u = speed * (p1 - p0) / |p1 - p0|. A control step moves the robot speed * dt
(one pixel) along the plan, plus noise; where less than that is left of the plan's first
segment it goes on along the next ones, and it stops at the plan's end. (Reading u as
(p1 - p0) / dt instead, with one path per time unit, makes the step shrink with the
distance left, 1/31 of it, while the noise does not: such a robot hovers about 0.07 from
the goal, outside the 2% tolerance, and never settles.) The first frame runs the full
diffusion (64 samples, collision rejection, then one pick per selection rule: the paper's
KDE, and the scan rule); every later frame warm-starts from the rest of the previous path,
from where the step reached, with a single denoising step on a single sample and the map
encodings reused.
Each rule drives its own robot from the same first-frame samples; all runs of a family, of
every rule, advance in lockstep, one denoiser call per frame. A run succeeds when the robot
comes within the goal tolerance without its true trajectory intruding more than half a
pixel into an obstacle; the rate is reported among the runs whose first-frame localization
succeeded, as in the paper.
"""

from dataclasses import dataclass

import numpy as np

from diffnav import metrics
from diffnav.constants import HORIZON
from diffnav.diffusion.posterior import RULES
from diffnav.paths import resample
from diffnav.se2 import wrap_angle
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.scenario import Scenario


@dataclass(frozen=True)
class ClosedLoopConfig:
    sigma_xy2: float = 0.1  # paper's S entry for x and y (multiplies dB_t)
    sigma_phi2: float = 0.05  # paper's S entry for phi
    dt: float = 1.0 / (HORIZON - 1)  # duration of one control step
    speed: float = 1.0  # along the plan, map half-widths per time unit: speed * dt = 0.032, one pixel
    max_frames: int = 200  # control steps before a run counts as not having arrived
    goal_tolerance: float = metrics.GOAL_TOL  # arrived: within this fraction of the map width per axis
    first_steps: int = 15  # denoising steps of the first, full plan
    num_samples: int = 64  # samples of the first plan
    replan_steps: int = 1  # denoising steps of each warm-started replan
    localization_tolerance: float = 0.05  # first-frame localization counts as successful within this
    batch: int = 8  # scenes per first-frame sampler call (8 x 64 samples)


@dataclass
class ClosedLoopRun:
    trace: np.ndarray  # (T, 3) true poses, start first
    first_path: np.ndarray  # (N, 3) the first frame's plan
    localized: bool  # first-frame localization within tolerance
    arrived: bool  # came within goal_tolerance of the goal
    collided: bool  # the true trajectory intruded into an obstacle
    frames: int  # control steps taken

    @property
    def success(self) -> bool:
        return self.arrived and not self.collided


def follow(paths: np.ndarray, distance: float) -> tuple[np.ndarray, np.ndarray]:
    """Move `distance` along each plan, never past its end: the displacement and the rest of the plan.

    # (M, N, 3) -> (M, 3) steps (heading wrapped), (M, N, 3) the remaining plan from the
    reached pose to the end, resampled evenly in arclength (the next frame's warm start).
    """
    steps, rests = np.empty((len(paths), 3)), np.empty_like(paths)
    n = paths.shape[1]
    for i, path in enumerate(paths):
        rests[i] = resample(path, distance, n)  # clamped to the path's end
        steps[i] = rests[i, 0] - path[0]
    steps[:, 2] = wrap_angle(steps[:, 2])
    return steps, rests


def run_closed_loop(
    navigator,
    scenarios: list[Scenario],
    rng: np.random.Generator,
    config: ClosedLoopConfig = ClosedLoopConfig(),
) -> dict[str, list[ClosedLoopRun]]:
    """Drive every scenario from its start toward its goal once per rule; runs[rule], one per scenario.

    The first frame's samples are drawn once and every rule in RULES picks its plan from
    them, so the rules differ only in that pick and in the noise of their own runs.
    """
    occupancy = np.stack([s.occupancy for s in scenarios])  # (M, 64, 64)
    goals = np.stack([s.goal for s in scenarios])  # (M, 3)
    true = np.stack([s.start for s in scenarios]).astype(np.float64)  # (M, 3)
    scans = np.stack([s.scan_noisy for s in scenarios])  # (M, 64)
    batches = [  # a few scenes per call bounds the denoiser's batch
        navigator.sample(occupancy[c], scans[c], config.num_samples, config.first_steps, rng, goals[c])
        for c in (slice(lo, lo + config.batch) for lo in range(0, len(scenarios), config.batch))
    ]
    first = np.concatenate([b.best(rule) for rule in RULES for b in batches])  # (R*M, N, 3) rule-major
    rows = np.tile(np.arange(len(scenarios)), len(RULES))  # (R*M,) the scenario of each run
    features = {k: v[rows] for k, v in navigator.encode(occupancy).items()}  # maps encoded once
    trace, frames = _drive(navigator, features, occupancy[rows], goals[rows], true[rows], first, rng, config)
    localized = metrics.localization_ok(first[:, 0], true[rows], config.localization_tolerance)  # (R*M,)
    runs: dict[str, list[ClosedLoopRun]] = {rule: [] for rule in RULES}
    for k in range(len(first)):
        rule, scenario = RULES[k // len(scenarios)], scenarios[rows[k]]
        t = trace[k, : frames[k] + 1]
        arrived = metrics.reaches_goal(t, scenario.goal, config.goal_tolerance)
        collided = metrics.collides(scenario.world, t)
        runs[rule].append(ClosedLoopRun(t, first[k], bool(localized[k]), arrived, collided, int(frames[k])))
    return runs


def _drive(navigator, features, occupancy, goals, true, paths, rng, config: ClosedLoopConfig):
    """Follow each plan at constant speed under the noise, replanning warm-started, until every robot
    arrives or max_frames pass. occupancy (K, 64, 64), goals (K, 3), true (K, 3) starts, paths
    (K, N, 3) first plans -> trace (K, T, 3) true poses and frames (K,) control steps taken."""
    noise_std = np.array([config.sigma_xy2, config.sigma_xy2, config.sigma_phi2]) * np.sqrt(config.dt)
    traces = [true.copy()]
    active = np.ones(len(true), bool)
    frames = np.zeros(len(true), np.int64)
    for _ in range(config.max_frames):
        step, rest = follow(paths, config.speed * config.dt)  # u * dt, map frame
        moved = true + step + noise_std * rng.standard_normal(true.shape)
        moved[:, 2] = wrap_angle(moved[:, 2])
        true = np.where(active[:, None], moved, true)
        frames += active
        traces.append(true.copy())
        gap = np.abs(true[:, :2] - goals[:, :2]).max(axis=1)
        active &= gap > config.goal_tolerance * metrics.MAP_WIDTH
        if not active.any():
            break
        scans = add_range_noise(raycast(occupancy, true), rng)  # (K, 64)
        paths = navigator.replan(features, scans, goals, rest, rng, steps=config.replan_steps)
    return np.stack(traces, axis=1), frames


def summarize(runs: list[ClosedLoopRun]) -> dict:
    """Success among runs whose first-frame localization succeeded (the paper's figure), and overall."""
    localized = [r for r in runs if r.localized]
    return {
        "runs": len(runs),
        "localized": len(localized),
        "success_given_localized": float(np.mean([r.success for r in localized]))
        if localized
        else float("nan"),
        "success_overall": float(np.mean([r.success for r in runs])) if runs else float("nan"),
        "collided": int(sum(r.collided for r in runs)),
        "mean_frames": float(np.mean([r.frames for r in runs])) if runs else float("nan"),
    }
