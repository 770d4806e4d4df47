"""The selection rules' cost: localize 512 x 10 and plan 64 x 5 with each rule, interleaved.

The posterior rule (the server's default since 0.8 of the engine) adds scan costs, pose modes and a
least-squares refinement to KDE's density; issue 15 allows it 10% of the KDE request's time.
Rounds alternate the rules so that a machine's load drifts into all of them alike.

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
        for op, call in calls.items():
            for rule in RULES:
                call(rule)  # warm-up: encodings, measurement models
            for _ in range(args.rounds):
                for rule in RULES:
                    for _ in range(args.reps):
                        t = time.perf_counter()
                        call(rule)
                        times[op][rule].append(time.perf_counter() - t)
        engine.close()
    out = {
        op: {rule: round(1e3 * float(np.median(ts)), 2) for rule, ts in by_rule.items()}
        for op, by_rule in times.items()
    }
    for by_rule in out.values():
        by_rule["posterior_vs_kde"] = round(by_rule["posterior"] / by_rule["kde"] - 1.0, 4)
    if args.json:
        print(json.dumps(out, indent=1))
    else:
        for op, by_rule in out.items():
            cells = ", ".join(f"{rule} {by_rule[rule]:.1f} ms" for rule in RULES)
            print(f"{op}: {cells} (posterior {100 * by_rule['posterior_vs_kde']:+.1f}% vs kde)")


if __name__ == "__main__":
    main()
