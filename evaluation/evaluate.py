"""`diffnav eval`: every section of the report on the bundles in a models directory.

A section that needs a model kind the directory lacks is skipped with a note; the numbers
go to results.json beside README.md and the PNGs.
"""

import datetime
import json
import os
import platform
import time
from dataclasses import asdict
from pathlib import Path

import numpy as np
from diffnav_eval import plots
from diffnav_eval.ambiguity import run_ambiguity
from diffnav_eval.calibration import REAL_MAPS_ROW, reliability, run_calibration
from diffnav_eval.closed_loop import ClosedLoopConfig, run_closed_loop, summarize
from diffnav_eval.localization_curves import STEPS as CURVE_STEPS
from diffnav_eval.localization_curves import run_localization_curves
from diffnav_eval.navigator import Navigator, find_bundles
from diffnav_eval.real_maps import run_real_maps
from diffnav_eval.report import NAMES, write_report
from diffnav_eval.robot_loop import SPEEDS, RobotConfig, run_robot_loop
from diffnav_eval.scenes import ambiguous_scenes
from diffnav_eval.table1 import STEPS as TABLE_STEPS
from diffnav_eval.table1 import run_table1
from diffnav_eval.testsets import localization_scenes, scenarios

PARTS = ("table1", "curves", "calibration", "ambiguity", "closed-loop", "robots", "real-maps")
FAMILIES = ("circles", "rects", "both")
ROBOT_FAMILIES = ("circles", "rects", "both", "floor")


def _json_default(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serializable: {type(x).__name__}")


def _trace_panel(title: str, scenario, run) -> dict:
    """A closed-loop picture panel: the map, the run's true trajectory and first plan, its outcome."""
    outcome = ("success" if run.success else "failure") + ("" if run.localized else " (not localized)")
    return {
        "occ": scenario.occupancy,
        "trace": run.trace,
        "first_path": run.first_path,
        "goal": scenario.goal,
        "title": f"{title}: {outcome}",
    }


def run_evaluation(
    models_dir: Path,
    out_dir: Path,
    scenes: int = 512,
    closed_loop_scenes: int | None = None,
    closed_loop_frames: int = ClosedLoopConfig.max_frames,
    robot_scenes: int = 64,
    robot_speeds: tuple[float, ...] = SPEEDS,
    real_poses: int = 64,
    samples: int = 64,
    table_steps: tuple[int, ...] = TABLE_STEPS,
    curve_steps: tuple[int, ...] = CURVE_STEPS,
    maps_dir: Path | None = None,
    parts: tuple[str, ...] = PARTS,
    seed: int = 0,
    command: str = "diffnav eval",
    log=print,
) -> dict:
    """Run the chosen parts, write the PNGs, results.json and README.md into out_dir."""
    t_start = time.perf_counter()
    unknown = set(parts) - set(PARTS)
    if unknown:
        raise ValueError(f"unknown parts {sorted(unknown)}; expected some of {', '.join(PARTS)}")
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    bundles = find_bundles(models_dir)
    localizer = Navigator(bundles["localizer"]) if "localizer" in bundles else None
    joint = Navigator(bundles["joint"]) if "joint" in bundles else None
    rng = np.random.default_rng(seed)
    results: dict = {"figures": {}, "notes": []}

    def skip(part: str, kind: str) -> None:
        results["notes"].append(f"{part} skipped: no {kind} bundle in {models_dir}.")
        log(f"skip {part}: no {kind} bundle")

    if "table1" in parts:
        if joint is None:
            skip("Table I", "joint")
        else:
            log(f"Table I: {scenes} scenes x {len(FAMILIES)} families, N_iter={table_steps}")
            test = {kind: scenarios(kind, scenes, seed) for kind in FAMILIES}
            results["table1"], panels = run_table1(joint, test, rng, table_steps, samples)
            results["figures"]["table1"] = plots.scene_grid(out_dir / "table1_scenes.png", panels).name
    if "curves" in parts:
        if localizer is None:
            skip("Fig. 6", "localizer")
        else:
            log(f"Fig. 6: {scenes} scenes x 2 families, steps {curve_steps}")
            test = {kind: localization_scenes(kind, scenes, seed) for kind in ("circles", "rects")}
            results["curves"] = run_localization_curves(localizer, test, rng, curve_steps, samples)
            results["figures"]["curves"] = plots.localization_curves_figure(
                out_dir / "localization_curves.png", results["curves"]
            ).name
    if "calibration" in parts:
        if localizer is None:
            skip("calibration", "localizer")
        else:
            log(f"calibration: {scenes} scenes x 3 families, the default rule's confidence")
            test = {
                kind: localization_scenes(kind, scenes, seed + 2) for kind in ("circles", "rects", "floor")
            }
            steps = localizer.manifest.sampler.localize_steps
            results["calibration"] = run_calibration(localizer, test, rng, steps, samples)
    if "ambiguity" in parts:
        if localizer is None:
            skip("ambiguity", "localizer")
        else:
            amb = ambiguous_scenes()
            log(f"ambiguity: {len(amb)} hand-built scenes")
            steps = localizer.manifest.sampler.localize_steps
            results["ambiguity"], amb_samples, candidates = run_ambiguity(
                localizer, amb, rng, 4 * samples, steps
            )
            results["figures"]["ambiguity"] = plots.ambiguity_figure(
                out_dir / "ambiguity.png", amb, amb_samples, candidates
            ).name
    if "closed-loop" in parts:
        if joint is None:
            skip("closed loop", "joint")
        else:
            count = closed_loop_scenes or scenes
            log(f"closed loop: {count} runs x {len(FAMILIES)} families")
            config = ClosedLoopConfig(num_samples=samples, max_frames=closed_loop_frames)
            results["closed_loop"], panels = {}, []
            for kind in FAMILIES:
                test = scenarios(kind, count, seed + 1)
                runs = run_closed_loop(joint, test, rng, config)
                results["closed_loop"][kind] = {rule: summarize(r) for rule, r in runs.items()}
                panels += [  # the first two scenes, each rule's run side by side
                    _trace_panel(f"{kind} #{i}, {NAMES[rule]}", s, rs[i])
                    for i, s in enumerate(test[:2])
                    for rule, rs in runs.items()
                ]
            results["figures"]["closed_loop"] = plots.closed_loop_figure(
                out_dir / "closed_loop.png", panels
            ).name
    if "robots" in parts:
        if joint is None:
            skip("robots", "joint")
        else:
            log(f"robots: {robot_scenes} runs x {len(ROBOT_FAMILIES)} families x speeds {robot_speeds}")
            test = {kind: scenarios(kind, robot_scenes, seed + 3) for kind in ROBOT_FAMILIES}
            config = RobotConfig(num_samples=samples)
            results["robots"], panels = run_robot_loop(models_dir, test, robot_speeds, config, seed, log)
            results["figures"]["robots"] = plots.closed_loop_figure(out_dir / "robots.png", panels).name
    if "real-maps" in parts:
        if maps_dir is None or not Path(maps_dir).is_dir():
            results["notes"].append(f"real maps skipped: no maps directory {maps_dir}.")
        elif localizer is None and joint is None:
            skip("real maps", "localizer or joint")
        else:
            log(f"real maps: {real_poses} poses per map in {maps_dir}")
            loc_steps = localizer.manifest.sampler.localize_steps if localizer is not None else 10
            results["real_maps"], panels = run_real_maps(
                localizer, joint, Path(maps_dir), real_poses, rng, loc_steps, TABLE_STEPS[1], samples
            )
            results["figures"]["real_maps"] = plots.scene_grid(out_dir / "real_maps.png", panels).name
    if results.get("calibration"):  # with the real maps' answers when that part ran
        rows = [r for r in results.get("real_maps", []) if "posterior_confidence" in r]
        if rows:
            results["calibration"][REAL_MAPS_ROW] = reliability(
                np.concatenate([r["posterior_confidence"] for r in rows]),
                np.concatenate([r["posterior_right_0.02"] for r in rows]),
            )
        figure = plots.reliability_figure(out_dir / "reliability.png", results["calibration"])
        results["figures"]["calibration"] = figure.name
    results["meta"] = {
        "command": command,
        "models": [n.ref for n in (localizer, joint) if n is not None],
        "samplers": {n.ref: asdict(n.sampler) for n in (localizer, joint) if n is not None},
        "machine": f"{platform.machine()}, {os.cpu_count()} CPUs, {platform.python_implementation()} "
        f"{platform.python_version()}",
        "date": datetime.datetime.now(datetime.UTC).strftime("%Y-%m-%d %H:%M UTC"),
        "seconds": time.perf_counter() - t_start,
        "scenes": scenes,
        "samples": samples,
        "closed_loop_frames": closed_loop_frames,
        "robot_scenes": robot_scenes,
        "seed": seed,
    }
    (out_dir / "results.json").write_text(json.dumps(results, indent=1, default=_json_default) + "\n")
    write_report(out_dir, results)
    return results
