"""Fig. 6: global localization error against the number of denoising steps, raw samples vs KDE.

For each scene the localizer draws 64 poses; MSE and MAE are over the position error of
every raw sample, and of the sample the KDE picks; the fraction within 2% uses
diffnav.metrics' per-axis rule. The classical matcher's figures on the same scenes are the
reference line.
"""

import time

import numpy as np
from diffnav_eval.classical import ScanMatcher
from diffnav_eval.testsets import LocalizationScenes

from diffnav import metrics

STEPS = (1, 2, 5, 10, 20, 50)


def _errors(estimates: np.ndarray, truth: np.ndarray) -> dict:
    """MSE and MAE of the position error.  # (..., 3), (..., 3)"""
    err = np.linalg.norm(estimates[..., :2] - truth[..., :2], axis=-1)
    return {"mse": float(np.mean(err**2)), "mae": float(np.mean(err))}


def run_localization_curves(
    localizer,
    scenes: dict[str, LocalizationScenes],
    rng: np.random.Generator,
    steps: tuple[int, ...] = STEPS,
    num_samples: int = 64,
    batch: int = 16,
) -> dict:
    """curves[family] with per-step lists (steps, mse_raw, mse_kde, mae_raw, mae_kde, within_2pct,
    within_5pct, seconds_per_scene) and the classical figures under "classical"."""
    curves = {}
    for kind, sc in scenes.items():
        c: dict = {k: [] for k in ("mse_raw", "mae_raw", "mse_kde", "mae_kde", "within_2pct", "within_5pct")}
        c["steps"], c["seconds_per_scene"] = list(steps), []
        for n in steps:
            t0 = time.perf_counter()
            raw, best = [], []
            for lo in range(0, len(sc.poses), batch):
                sl = slice(lo, lo + batch)
                samples = localizer.sample(sc.occupancy[sl], sc.scans[sl], num_samples, n, rng)
                raw.append(samples.poses[:, :, 0])  # (m, S, 3)
                best.append(samples.best()[:, 0])  # (m, 3)
            c["seconds_per_scene"].append((time.perf_counter() - t0) / len(sc.poses))
            raw, best = np.concatenate(raw), np.concatenate(best)
            e_raw, e_kde = _errors(raw, sc.poses[:, None]), _errors(best, sc.poses)
            c["mse_raw"].append(e_raw["mse"])
            c["mae_raw"].append(e_raw["mae"])
            c["mse_kde"].append(e_kde["mse"])
            c["mae_kde"].append(e_kde["mae"])
            c["within_2pct"].append(float(metrics.localization_ok(best, sc.poses, 0.02).mean()))
            c["within_5pct"].append(float(metrics.localization_ok(best, sc.poses, 0.05).mean()))
        c["classical"] = classical_localization(sc)
        curves[kind] = c
    return curves


def classical_localization(sc: LocalizationScenes) -> dict:
    """The scan matcher on the same scenes: errors, success and seconds per scan (map setup included)."""
    t0 = time.perf_counter()
    poses = np.stack([ScanMatcher(o).match(s).pose for o, s in zip(sc.occupancy, sc.scans, strict=True)])
    seconds = (time.perf_counter() - t0) / len(poses)
    return _errors(poses, sc.poses) | {
        "within_2pct": float(metrics.localization_ok(poses, sc.poses, 0.02).mean()),
        "within_5pct": float(metrics.localization_ok(poses, sc.poses, 0.05).mean()),
        "seconds_per_scene": seconds,
    }
