"""Table I: joint global localization and planning on held-out synthetic scenes, beside the paper.

Per family, every scene gets 64 samples at each N_iter; samples colliding with the raster
or jumping between poses are rejected and each selection rule picks one
(Navigator.sample): the paper's KDE, and the scan rule (the sample whose start pose the
scan fits best); diffnav.metrics judges both picks of the same samples against the exact
geometry. The classical pipeline (scan matching, then the expert from the pose found)
runs on the same scenes with the same rules.
"""

import numpy as np
from diffnav_eval.classical import plan_classical

from diffnav import metrics
from diffnav.diffusion.posterior import RULES
from diffnav.sim.scenario import Scenario

STEPS = (5, 15, 50)  # the paper's N_iter
TOLERANCES = (0.02, 0.05)
PAPER = {  # Table I of the paper: success (%) at N_iter = 5/15/50, and the length increase (%)
    "circles": {0.02: (81.3, 83.4, 83.6), 0.05: (88.1, 89.1, 88.6), "length": 0.5},
    "rects": {0.02: (64.5, 66.4, 68.9), 0.05: (76.8, 77.7, 79.9), "length": None},
    "both": {0.02: (73.0, 73.2, 73.8), 0.05: (82.6, 83.2, 82.6), "length": None},
}


def _judge(scenarios: list[Scenario], paths: list[np.ndarray | None]) -> dict:
    """Success at each tolerance, the reasons for failing, and the length against the expert."""
    out: dict = {}
    lengths, expert_lengths = [], []
    for tol in TOLERANCES:
        outcomes = [
            None if p is None else metrics.evaluate_plan(s.world, p, s.start, s.goal, tol)
            for s, p in zip(scenarios, paths, strict=True)
        ]
        out[f"success_{tol}"] = float(np.mean([o is not None and o.success for o in outcomes]))
        if tol == TOLERANCES[0]:
            out["failures"] = {
                "no_path": int(sum(o is None for o in outcomes)),
                "not_well_formed": int(sum(o is not None and not o.well_formed for o in outcomes)),
                "collides": int(sum(o is not None and not o.collision_free for o in outcomes)),
                "misses_goal": int(sum(o is not None and not o.reaches_goal for o in outcomes)),
                "not_localized": int(sum(o is not None and not o.localized for o in outcomes)),
            }
        else:
            for s, o in zip(scenarios, outcomes, strict=True):
                if o is not None and o.success:
                    lengths.append(o.length)
                    expert_lengths.append(float(metrics.path_length(s.path)))
    # The paper's figure: total length of the successful solutions over the expert's, minus one.
    out["length_increase"] = float(sum(lengths) / sum(expert_lengths) - 1.0) if lengths else float("nan")
    return out


def run_table1(
    joint,
    scenes: dict[str, list[Scenario]],
    rng: np.random.Generator,
    steps: tuple[int, ...] = STEPS,
    num_samples: int = 64,
    batch: int = 8,
    panels_per_family: int = 4,
) -> tuple[dict, list[dict]]:
    """Results per family and the picture panels (a few scenes at the middle N_iter).

    results[family]["diffusion"][rule] is one row per N_iter for each rule in RULES.
    """
    results: dict = {}
    panels: list[dict] = []
    for kind, scenarios in scenes.items():
        occupancy = np.stack([s.occupancy for s in scenarios])  # (M, 64, 64)
        scans = np.stack([s.scan_noisy for s in scenarios])  # (M, 64)
        goals = np.stack([s.goal for s in scenarios])  # (M, 3)
        family = {"scenes": len(scenarios), "steps": list(steps), "diffusion": {r: [] for r in RULES}}
        for n in steps:
            batches = [
                joint.sample(occupancy[sl], scans[sl], num_samples, n, rng, goals=goals[sl])
                for sl in (slice(lo, lo + batch) for lo in range(0, len(scenarios), batch))
            ]
            for rule in RULES:
                paths = np.concatenate([b.best(rule) for b in batches])  # (M, N, 3)
                seconds = sum(b.seconds[rule] for b in batches) / len(scenarios)
                row = _judge(scenarios, list(paths)) | {"steps": n, "seconds_per_scene": seconds}
                family["diffusion"][rule].append(row)
            if n == steps[len(steps) // 2]:
                panels += _panels(kind, scenarios[:panels_per_family], batches[0], n)
        family["classical"], classical_paths = _classical(scenarios)
        for panel in panels:
            if panel["family"] == kind:
                panel["classical"] = classical_paths[panel["scenario"]]
        results[kind] = family
    return results, panels


def _classical(scenarios: list[Scenario]) -> tuple[dict, list]:
    """The classical pipeline's row (success, mean latencies) and its paths."""
    runs = [plan_classical(s.occupancy, s.world, s.scan_noisy, s.goal) for s in scenarios]
    row = _judge(scenarios, [r.path for r in runs])
    row["localize_s"] = float(np.mean([r.localize_s for r in runs]))
    row["plan_s"] = float(np.mean([r.plan_s for r in runs]))
    return row, [r.path for r in runs]


def _panels(kind: str, scenarios: list[Scenario], samples, steps: int) -> list[dict]:
    panels = []
    for i, s in enumerate(scenarios[: len(samples.poses)]):
        panels.append(
            {
                "occ": s.occupancy,
                "pose": s.start,
                "scan": s.scan_noisy,
                "samples": samples.poses[i][samples.valid[i]][:16],
                "path": samples.best("kde")[i],
                "path_scan": samples.best("scan")[i],
                "expert": s.path,
                "goal": s.goal,
                "title": f"{kind} #{i}, N_iter={steps}",
                "scenario": i,
                "family": kind,
            }
        )
    return panels
