"""The selection rules' cost: localize 512 x 10 and plan 64 x 5 with each rule, interleaved.

The posterior rule (the server's default since 0.8 of the engine) adds scan costs, pose modes and a
least-squares refinement to KDE's density; issue 15 allows it 10% of the KDE request's time.
Calls alternate the rules one by one, so that a machine's load drifts into all of them alike, and
the whole call's extra is the median, over the turns, of the posterior call less the KDE call of
the same turn (the same draws). The graph calls are the same for every rule and their time varies
by several ms between minutes on a shared VM, so the figure that isolates the rule is its own part
of the engine's timing (`timing_ms["select"]`: selection, modes, refinement), reported beside the
whole call and as a share of KDE's whole call.
(A plan chooses inside its sampling stage, so there only the whole call tells.)

    .venv/bin/python benchmarks/bench_selection.py [--rounds 5] [--reps 10] [--json]
"""

import argparse
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent))
from bench_engine import engine_scene  # noqa: E402

RULES = ("kde", "scan", "posterior")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models-dir", type=Path, default=None, help="bundles (default: models/)")
    parser.add_argument("--rounds", type=int, default=5)
    parser.add_argument("--reps", type=int, default=10, help="calls per rule and round")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    from diffnav_client.load import synthetic_scenario
    from diffnav_server.engine import Engine

    occ, scan, goal = engine_scene(synthetic_scenario())
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(args.models_dir, Path(data))
        map_id = engine.put_map(occ).map_id
        calls = {
            "localize 512x10": lambda rule: engine.localize(map_id, scan, 512, 10, seed=1, selection=rule),
            "plan 64x5": lambda rule: engine.plan(map_id, scan, goal, 64, 5, seed=1, selection=rule),
        }
        times = {op: {rule: [] for rule in RULES} for op in calls}
        select = {op: {rule: [] for rule in RULES} for op in calls}  # the engine's own select time, ms
        for op, call in calls.items():
            for rule in RULES:
                call(rule)  # warm-up: encodings, measurement models
            for _ in range(args.rounds * args.reps):
                for rule in RULES:  # one call of each in turn: the VM's drift lands on all alike
                    t = time.perf_counter()
                    answer = call(rule)
                    times[op][rule].append(time.perf_counter() - t)
                    select[op][rule].append(answer.timing_ms["select"])
        engine.close()
    out = {
        op: {rule: round(1e3 * float(np.median(ts)), 2) for rule, ts in by_rule.items()}
        for op, by_rule in times.items()
    }
    for op, by_rule in out.items():
        # Paired: each posterior call against the KDE call of its turn (the same draws).
        paired = np.array(times[op]["posterior"]) - np.array(times[op]["kde"])
        by_rule["posterior_vs_kde"] = round(1e3 * float(np.median(paired)) / by_rule["kde"], 4)
        by_rule["select_ms"] = {rule: round(float(np.median(v)), 2) for rule, v in select[op].items()}
        extra = by_rule["select_ms"]["posterior"] - by_rule["select_ms"]["kde"]
        by_rule["posterior_select_extra_vs_kde_total"] = round(extra / by_rule["kde"], 4)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for op, by_rule in out.items():
            cells = ", ".join(f"{rule} {by_rule[rule]:.1f} ms" for rule in RULES)
            sel = ", ".join(f"{rule} {v:.2f} ms" for rule, v in by_rule["select_ms"].items())
            print(f"{op}: {cells} (posterior {100 * by_rule['posterior_vs_kde']:+.1f}% vs kde)")
            extra = 100 * by_rule["posterior_select_extra_vs_kde_total"]
            print(f"    select: {sel}; the posterior's extra select time = {extra:.1f}% of kde's whole call")


if __name__ == "__main__":
    main()
