"""Fig. 6: global localization error against the number of denoising steps, raw samples vs the picks.

For each scene the localizer draws 64 poses; MSE, MAE and the fractions within 2% and 5%
(diffnav.metrics' per-axis rule) are over every raw sample, and over the sample each
selection rule picks (the paper's KDE, and the scan rule: the sample whose pose the scan
fits best). The classical matcher's figures on the same scenes are the reference line.
"""

import time

import numpy as np
from diffnav_eval.classical import ScanMatcher
from diffnav_eval.testsets import LocalizationScenes

from diffnav import metrics
from diffnav.diffusion.posterior import RULES

STEPS = (1, 2, 5, 10, 20, 50)
SOURCES = ("raw", *RULES)  # every raw sample, then each rule's pick
METRICS = ("mse", "mae", "within_2pct", "within_5pct")


def _errors(estimates: np.ndarray, truth: np.ndarray) -> dict:
    """MSE and MAE of the position error, and the fractions localized within 2% and 5%.

    # (..., 3), (..., 3) broadcast against each other
    """
    err = np.linalg.norm(estimates[..., :2] - truth[..., :2], axis=-1)
    return {
        "mse": float(np.mean(err**2)),
        "mae": float(np.mean(err)),
        "within_2pct": float(metrics.localization_ok(estimates, truth, 0.02).mean()),
        "within_5pct": float(metrics.localization_ok(estimates, truth, 0.05).mean()),
    }


def run_localization_curves(
    localizer,
    scenes: dict[str, LocalizationScenes],
    rng: np.random.Generator,
    steps: tuple[int, ...] = STEPS,
    num_samples: int = 64,
    batch: int = 16,
) -> dict:
    """curves[family]: per-step lists `{metric}_{source}` (METRICS x SOURCES) and
    `seconds_per_scene_{rule}`, "steps", and the classical figures under "classical"."""
    curves = {}
    for kind, sc in scenes.items():
        c: dict = {f"{m}_{src}": [] for m in METRICS for src in SOURCES}
        c |= {f"seconds_per_scene_{rule}": [] for rule in RULES}
        c["steps"] = list(steps)
        for n in steps:
            batches = [
                localizer.sample(sc.occupancy[sl], sc.scans[sl], num_samples, n, rng)
                for sl in (slice(lo, lo + batch) for lo in range(0, len(sc.poses), batch))
            ]
            raw = np.concatenate([b.poses[:, :, 0] for b in batches])  # (M, S, 3)
            estimates = {"raw": (raw, sc.poses[:, None])}  # source -> (estimates, truth), broadcastable
            for rule in RULES:
                estimates[rule] = (np.concatenate([b.best(rule)[:, 0] for b in batches]), sc.poses)  # (M, 3)
                c[f"seconds_per_scene_{rule}"].append(sum(b.seconds[rule] for b in batches) / len(sc.poses))
            for src, (est, truth) in estimates.items():
                for m, value in _errors(est, truth).items():
                    c[f"{m}_{src}"].append(value)
        c["classical"] = classical_localization(sc)
        curves[kind] = c
    return curves


def classical_localization(sc: LocalizationScenes) -> dict:
    """The scan matcher on the same scenes: errors, success and seconds per scan (map setup included)."""
    t0 = time.perf_counter()
    poses = np.stack([ScanMatcher(o).match(s).pose for o, s in zip(sc.occupancy, sc.scans, strict=True)])
    seconds = (time.perf_counter() - t0) / len(poses)
    return _errors(poses, sc.poses) | {"seconds_per_scene": seconds}
