"""Held-out evaluation scenes, drawn from seeds that training never uses.

Table I and the closed loop need full scenarios (world, scan, goal, expert path); the
localization curves only a world, a free pose and its scan, which is much cheaper.
"""

from dataclasses import dataclass

import numpy as np

from diffnav.sim.scenario import Scenario, sample_scenario
from diffnav.train.data import localization_scenes as held_out_localization

EVAL_SEED = 20_240_601  # far from the small seeds that data generation and training use
FAMILY_SEEDS = {"circles": 0, "rects": 1, "both": 2, "floor": 3}


def _rng(kind: str, seed: int, purpose: int) -> np.random.Generator:
    return np.random.default_rng([EVAL_SEED, seed, FAMILY_SEEDS[kind], purpose])


def scenarios(kind: str, count: int, seed: int = 0) -> list[Scenario]:
    """`count` full scenarios of one family (the simulator discards invalid ones and draws again)."""
    rng = _rng(kind, seed, 0)
    out: list[Scenario] = []
    for _ in range(50 * count):
        if len(out) == count:
            break
        scenario = sample_scenario(kind, rng)
        if scenario is not None:
            out.append(scenario)
    if len(out) < count:
        raise RuntimeError(f"only {len(out)} of {count} {kind} scenarios could be generated")
    return out


@dataclass
class LocalizationScenes:
    """Scenes for global localization only: rasters, true poses and noisy scans."""

    occupancy: np.ndarray  # (M, 64, 64) bool
    poses: np.ndarray  # (M, 3)
    scans: np.ndarray  # (M, 64) with range noise, inf = no hit


def localization_scenes(kind: str, count: int, seed: int = 0) -> LocalizationScenes:
    """The training-time held-out draw (diffnav.train.data, numpy only) on the evaluation seeds."""
    scenes = held_out_localization(kind, count, _rng(kind, seed, 1))
    return LocalizationScenes(scenes["occupancy"], scenes["start"], scenes["scan_noisy"])
