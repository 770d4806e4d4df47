"""Closed-loop navigation with warm-started replanning (the paper's "Closed loop control").

The system is dx = u dt + S dB_t on (x, y, phi), with S read literally as the paper writes
it: S = diag(sigma_xy^2, sigma_xy^2, sigma_phi^2) multiplies the Brownian motion, with
sigma_xy^2 = 0.1 and sigma_phi^2 = 0.05. Time: one path (HORIZON poses) spans one unit, so
a control step lasts dt = 1 / (HORIZON - 1) and the per-step noise has standard deviation
S * sqrt(dt) (0.018 in x and y, about half a pixel; 0.009 rad in phi). The control is the
finite difference of the plan's first two poses, u = (p1 - p0) / dt, in the map frame: the
robot moves by the displacement the plan asks for, plus noise. The first frame runs the full
diffusion (64 samples, collision rejection, KDE); every later frame warm-starts from the
previous path, advanced by one step, with a single denoising step on a single sample and
the map encodings reused. All runs of a family advance in lockstep, one denoiser call per
frame. A run succeeds when the robot comes within the goal tolerance without its true
trajectory intruding more than half a pixel into an obstacle; the rate is reported among
the runs whose first-frame localization succeeded, as in the paper.
"""

from dataclasses import dataclass

import numpy as np

from diffnav import metrics
from diffnav.constants import HORIZON
from diffnav.se2 import wrap_angle
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.scenario import Scenario


@dataclass(frozen=True)
class ClosedLoopConfig:
    sigma_xy2: float = 0.1  # paper's S entry for x and y (multiplies dB_t)
    sigma_phi2: float = 0.05  # paper's S entry for phi
    dt: float = 1.0 / (HORIZON - 1)  # duration of one control step: one path segment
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


def advance(paths: np.ndarray) -> np.ndarray:
    """Drop each path's first pose and resample the rest to N poses evenly in arclength.  # (M, N, 3)"""
    out = np.empty_like(paths)
    n = paths.shape[1]
    for i, path in enumerate(paths):
        rest = path[1:]
        s = np.concatenate([[0.0], np.cumsum(np.hypot(*np.diff(rest[:, :2], axis=0).T))])  # (N-1,)
        target = np.linspace(0.0, s[-1], n) if s[-1] > 0 else np.zeros(n)
        phi = np.unwrap(rest[:, 2])
        out[i, :, 0] = np.interp(target, s, rest[:, 0])
        out[i, :, 1] = np.interp(target, s, rest[:, 1])
        out[i, :, 2] = wrap_angle(np.interp(target, s, phi))
    return out


def run_closed_loop(
    navigator,
    scenarios: list[Scenario],
    rng: np.random.Generator,
    config: ClosedLoopConfig = ClosedLoopConfig(),
) -> list[ClosedLoopRun]:
    """Drive every scenario from its start toward its goal; returns one run per scenario."""
    occupancy = np.stack([s.occupancy for s in scenarios])  # (M, 64, 64)
    goals = np.stack([s.goal for s in scenarios])  # (M, 3)
    true = np.stack([s.start for s in scenarios]).astype(np.float64)  # (M, 3)
    scans = np.stack([s.scan_noisy for s in scenarios])  # (M, 64)
    chunks = [slice(lo, lo + config.batch) for lo in range(0, len(scenarios), config.batch)]
    first = np.concatenate(  # (M, N, 3): a few scenes per call bounds the denoiser's batch
        [
            navigator.sample(
                occupancy[c], scans[c], config.num_samples, config.first_steps, rng, goals[c]
            ).best()
            for c in chunks
        ]
    )
    localized = metrics.localization_ok(first[:, 0], true, config.localization_tolerance)  # (M,)
    features = navigator.encode(occupancy)
    noise_std = np.array([config.sigma_xy2, config.sigma_xy2, config.sigma_phi2]) * np.sqrt(config.dt)
    traces = [true.copy()]
    paths = first
    active = np.ones(len(scenarios), bool)
    frames = np.zeros(len(scenarios), np.int64)
    for _ in range(config.max_frames):
        step = paths[:, 1] - paths[:, 0]  # u * dt: the plan's first displacement, map frame
        step[:, 2] = wrap_angle(step[:, 2])
        moved = true + step + noise_std * rng.standard_normal(true.shape)
        moved[:, 2] = wrap_angle(moved[:, 2])
        true = np.where(active[:, None], moved, true)
        frames += active
        traces.append(true.copy())
        gap = np.abs(true[:, :2] - goals[:, :2]).max(axis=1)
        active &= gap > config.goal_tolerance * metrics.MAP_WIDTH
        if not active.any():
            break
        scans = add_range_noise(raycast(occupancy, true), rng)  # (M, 64)
        paths = navigator.replan(features, scans, goals, advance(paths), rng, steps=config.replan_steps)
    trace = np.stack(traces, axis=1)  # (M, T, 3)
    runs = []
    for i, scenario in enumerate(scenarios):
        t = trace[i, : frames[i] + 1]
        arrived = metrics.reaches_goal(t, goals[i], config.goal_tolerance)
        collided = metrics.collides(scenario.world, t)
        runs.append(ClosedLoopRun(t, first[i], bool(localized[i]), arrived, collided, int(frames[i])))
    return runs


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
