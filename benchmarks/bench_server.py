"""Server speed over loopback: a real `diffnav serve` process against in-process engine calls.

    .venv/bin/python benchmarks/bench_server.py [--models-dir models] [--duration 60] [--json]

Sections, each a p50 over `--reps` calls: in-process `Engine.plan` 64 x 5 and `Engine.replan`;
REST and gRPC plan 64 x 5; a gRPC Replan stream's round trip (the engine's default warm start,
with the share of replans warm-started rather than full-plan fallbacks: random-init models
always fall back). Each over-the-wire figure also reports the part of the round trip outside
the engine's own timing_ms["total"] (what the server adds). Server overhead for plan = REST
p50 / in-process p50 - 1. Last, 32 concurrent gRPC streaming sessions for `--duration` s
(throughput, p99, errors) through diffnav-load's closed loop. The server and this process
share the machine's cores, as a client on the same host would.
"""

import argparse
import asyncio
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "server"))  # ServerProcess: the test suite's server launcher

TARGETS = {  # name -> (target, "<=" or ">=")
    "grpc_replan_stream_p50_ms": (5.0, "<="),
    "rest_plan_64x5_p50_ms": (110.0, "<="),
    "plan_server_overhead_pct": (10.0, "<="),
    "stream_32_sessions_errors": (0, "<="),
}


def timed(call, reps: int, warmup: int = 3) -> tuple[float, float, list]:
    """p50 round trip of `call` (ms), p50 of the part its answer's timing_ms["total"] does not cover
    (transport, validation, encoding: what the server adds to the engine), and the answers."""
    for _ in range(warmup):
        call()
    trips, answers = [], []
    for _ in range(reps):
        t0 = time.perf_counter()
        answers.append(call())
        trips.append((time.perf_counter() - t0) * 1e3)
    outside = [t - a.timing_ms["total"] for t, a in zip(trips, answers, strict=True)]
    return float(np.median(trips)), float(np.median(outside)), answers


def in_process_ms(models_dir: Path, scene: dict, reps: int) -> dict:
    """p50 of `Engine.plan` 64 x 5 and of `Engine.replan` (one session) in this process."""
    from bench_engine import engine_scene  # benchmarks/, beside this script
    from diffnav_server.engine import Engine

    occ, scan, goal = engine_scene(scene)  # read the way the REST server reads the request
    with tempfile.TemporaryDirectory() as data_dir:
        engine = Engine.from_dirs(models_dir, Path(data_dir))
        try:
            map_id = engine.put_map(occ).map_id
            plan, _, _ = timed(lambda: engine.plan(map_id, scan, goal, num_samples=64, steps=5, seed=0), reps)
            session_id, _ = engine.open_session(map_id, scan, goal)
            replan, _, _ = timed(lambda: engine.replan(session_id, scan), reps * 4)
        finally:
            engine.close()
    return {"in_process_plan_64x5_p50_ms": plan, "in_process_replan_p50_ms": replan}


def streaming_sessions(server, duration: float, concurrency: int) -> dict:
    from diffnav_client.load import parse_args, run_level, synthetic_scenario

    args = parse_args(  # the load tester's own options, as `diffnav-load` would take them
        ["--url", server.url, "--grpc-url", server.grpc, "--transport", "grpc", "--op", "replan"]
        + ["--num-samples", "64", "--duration", str(duration), "--max-in-flight", str(concurrency)]
    )
    result = asyncio.run(run_level(args, synthetic_scenario(), concurrency, None))
    return {
        "requests": result.requests,
        "errors": result.errors,
        "throughput_per_s": result.throughput,
        "p50_ms": result.latency_ms.get("p50"),
        "p99_ms": result.latency_ms.get("p99"),
        "max_ms": result.latency_ms.get("max"),
        "warm_start_fraction": result.warm_start_fraction,
    }


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models-dir", type=Path, default=ROOT / "models")
    parser.add_argument("--duration", type=float, default=60.0, help="seconds of the 32-session run")
    parser.add_argument("--sessions", type=int, default=32)
    parser.add_argument("--reps", type=int, default=50, help="timed calls per latency figure")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    if not any(args.models_dir.glob("*/manifest.json")):
        parser.error(f"no model bundles under {args.models_dir} (pass --models-dir)")

    from conftest import ServerProcess
    from diffnav_client import DiffnavClient
    from diffnav_client.load import synthetic_scenario

    scene = synthetic_scenario()
    figures: dict = {"models_dir": str(args.models_dir)}
    figures.update(in_process_ms(args.models_dir, scene, args.reps))
    with tempfile.TemporaryDirectory() as tmp:
        server = ServerProcess(args.models_dir, Path(tmp) / "data", ("--log-level", "warning")).start()
        try:
            with (
                DiffnavClient(server.url) as rest,
                DiffnavClient(server.grpc, transport="grpc") as grpc_client,
            ):
                figures["models"] = [f"{m.name}@{m.version}" for m in rest.models()]
                map_id = rest.put_map(scene["map"]).map_id
                plan = dict(num_samples=64, steps=5, seed=0)
                for name, client in (("rest", rest), ("grpc", grpc_client)):
                    p50, outside, _ = timed(
                        lambda c=client: c.plan(map_id, scene["scan"], scene["goal"], **plan), args.reps
                    )
                    figures[f"{name}_plan_64x5_p50_ms"] = p50
                    figures[f"{name}_plan_outside_engine_p50_ms"] = outside
                with grpc_client.replan_session(map_id, scene["goal"], scene["scan"]) as session:
                    p50, outside, answers = timed(lambda: session.replan(scene["scan"]), args.reps * 4)
                figures["grpc_replan_stream_p50_ms"] = p50
                figures["grpc_replan_outside_engine_p50_ms"] = outside
                figures["grpc_replan_warm_start_fraction"] = float(np.mean([a.warm_start for a in answers]))
            in_process = figures["in_process_plan_64x5_p50_ms"]
            figures["plan_server_overhead_pct"] = 100.0 * (
                figures["rest_plan_64x5_p50_ms"] / in_process - 1.0
            )
            figures["plan_outside_engine_pct"] = (
                100.0 * figures["rest_plan_outside_engine_p50_ms"] / in_process
            )
            stream = streaming_sessions(server, args.duration, args.sessions)
            figures[f"stream_{args.sessions}_sessions"] = stream
            figures["stream_32_sessions_errors"] = sum(stream["errors"].values())
        finally:
            server.stop()

    verdicts = {}
    for name, (target, sense) in TARGETS.items():
        value = figures[name]
        verdicts[name] = value <= target if sense == "<=" else value >= target
    if args.json:
        print(json.dumps({"figures": figures, "pass": verdicts}, indent=2))
    else:
        for name, value in figures.items():
            mark = (
                ""
                if name not in verdicts
                else (" PASS" if verdicts[name] else " FAIL")
                + f" (target {TARGETS[name][1]} {TARGETS[name][0]})"
            )
            shown = f"{value:.2f}" if isinstance(value, float) else value
            print(f"{name:32} {shown}{mark}")
    return 0 if all(verdicts.values()) else 1


if __name__ == "__main__":
    sys.exit(main())
