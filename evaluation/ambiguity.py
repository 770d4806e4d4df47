"""Ambiguity (the paper's Fig. 7): do the samples cover every true mode of a symmetric map?

The scan at the true pose is the same at every mode (evaluation.scenes), so a perfect
localizer's samples split among all of them. The classical matcher returns one pose; its
near-optimal candidates (within one missed ray of the best cost) are reported as well,
since a user could inspect them. Where a single answer is wanted, each selection rule's pick
(the paper's KDE, and the scan rule) is checked against the modes: with the truth several
poses, a pick on any of them is as right as the scan allows.
"""

import numpy as np
from diffnav_eval.classical import ScanMatcher
from diffnav_eval.scenes import AmbiguousScene, mode_coverage, within_tolerance

from diffnav.diffusion.posterior import RULES
from diffnav.sim.lidar import raycast

MODE_TOL = 0.05  # a sample hits a mode when within the 5% tolerance of it
NEAR_OPTIMAL = 1.0  # classical candidates within this cost (one missed ray) of the best


def run_ambiguity(
    localizer, scenes: list[AmbiguousScene], rng: np.random.Generator, num_samples: int = 256, steps: int = 10
) -> tuple[list[dict], list[np.ndarray], list[np.ndarray]]:
    """Per-scene coverage rows, the diffusion samples (S, 3) and the classical candidates (C, 3).

    Each row's `{rule}_pick_mode` is the index of the true mode the rule's pick lies on (None: off
    every mode).
    """
    rows, samples, candidates = [], [], []
    for scene in scenes:
        scan = raycast(scene.occupancy, scene.pose)  # (64,) the same at every mode
        drawn = localizer.sample(scene.occupancy[None], scan[None], num_samples, steps, rng)
        poses = drawn.poses[0, :, 0]  # (S, 3)
        match = ScanMatcher(scene.occupancy).match(scan)
        near = match.candidates[match.candidate_costs <= match.candidate_costs[0] + NEAR_OPTIMAL]
        row = {
            "scene": scene.name,
            "modes": len(scene.modes),
            "diffusion": mode_coverage(poses, scene.modes, MODE_TOL),
            "classical_best": mode_coverage(match.pose[None], scene.modes, MODE_TOL),
            "classical_candidates": mode_coverage(near, scene.modes, MODE_TOL),
        }
        for rule in RULES:
            row[f"{rule}_pick_mode"] = pick_mode(drawn.best(rule)[0, 0], scene.modes)
        row["mode_weights"], row["mode_shares"] = true_mode_weights(
            drawn.choices["posterior"][0].modes, poses, scene
        )
        rows.append(row)
        samples.append(poses)
        candidates.append(match.candidates)
    return rows, samples, candidates


def true_mode_weights(modes, poses: np.ndarray, scene: AmbiguousScene) -> tuple[list[float], list[float]]:
    """Per true mode: the posterior weight of the answer's modes on it, and the share of samples on it.

    # Modes of the posterior rule, samples (S, 3). A true pose is covered when some mode of weight
    # >= 0.5 / k lies on it (the contract's "comparable weights" for k equally consistent poses).
    """
    on_mode = within_tolerance(modes.poses, scene.modes, MODE_TOL)  # (M, K) true mode x answer mode
    weights = (on_mode * modes.weights[None]).sum(axis=1)  # (M,)
    shares = within_tolerance(poses, scene.modes, MODE_TOL).mean(axis=1)  # (M,)
    return weights.tolist(), shares.tolist()


def pick_mode(pick: np.ndarray, modes: np.ndarray) -> int | None:
    """Index of the first true mode within MODE_TOL of the pick, None when it is on none.  # (3,), (M, 3)"""
    on = np.flatnonzero(within_tolerance(pick, modes, MODE_TOL)[:, 0])  # (hits,)
    return int(on[0]) if on.size else None
