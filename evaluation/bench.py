"""`diffnav bench`: the speed figures side by side in one run on this machine.

- engine vs eager torch, replan 1x1 / plan 64x5 / localize 512x10, dynamic batching on and
  off: benchmarks/bench_engine.py's functions, on the same bundles;
- in-process vs REST vs gRPC: a real `diffnav serve` process on free loopback ports, called
  with the client SDK on the same map and scan as the in-process figures;
- the classical baseline: matcher setup, branch-and-bound and exhaustive matching, expert.
"""

import importlib.util
import json
import os
import platform
import socket
import subprocess
import sys
import tempfile
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent


def _bench_engine_module():
    """benchmarks/bench_engine.py (a script, not a package) as a module."""
    spec = importlib.util.spec_from_file_location("bench_engine", ROOT / "benchmarks" / "bench_engine.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _percentiles(seconds: list[float]) -> dict:
    ms = np.asarray(seconds) * 1000.0
    return {"p50_ms": float(np.median(ms)), "p99_ms": float(np.percentile(ms, 99))}


def bench_engine(models_dir: Path | None, results: dict, runs: list[Path] | None = None) -> None:
    """benchmarks/bench_engine.py --json in a child process: replan, plan, localize, ORT vs eager torch
    (on random-init real-size models when no models_dir is given: speed depends on the architecture,
    not the weights; beside the bundles, on their training runs when given), batching on and off,
    memory."""
    cmd = [sys.executable, str(ROOT / "benchmarks" / "bench_engine.py"), "--json"]
    if models_dir is not None:
        cmd += ["--models-dir", str(models_dir)]
    if runs:
        cmd += ["--runs", *map(str, runs)]
    child = subprocess.run(cmd, capture_output=True, text=True, cwd=ROOT)
    if child.returncode != 0:
        raise RuntimeError(f"bench_engine.py failed: {child.stderr[-2000:]}")
    results["engine"] = json.loads(child.stdout[child.stdout.index("{") :])


def _measure(plan, localize, replan_step, repeats: int, replans: int, median_ms) -> dict:
    """The same three requests through one transport: plan 64x5, localize 512x10, replan 1x1."""
    times = []
    for _ in range(replans):
        t = time.perf_counter()
        replan_step()
        times.append(time.perf_counter() - t)
    return {
        "plan_64x5_ms": median_ms(plan, repeats),
        "localize_512x10_ms": median_ms(localize, max(repeats // 2, 1)),
        **{f"replan_1x1_{k}": v for k, v in _percentiles(times[5:]).items()},
    }


def bench_server(be, models_dir: Path, results: dict, repeats: int = 6, replans: int = 60) -> None:
    """In-process engine vs REST vs gRPC: the same requests on the same map, scan and engine limits
    (the server's defaults, so a replan whose start jumps falls back to a full plan in all three).

    The scene is the load tester's synthetic scenario: a scan ray-marched from a pose on the map.
    Its scan never changes, so the robot reports that it holds still (zero odometry).
    """
    from diffnav_client import DiffnavClient, Odometry
    from diffnav_client.load import synthetic_scenario
    from diffnav_server.engine import Engine
    from diffnav_server.engine import Odometry as EngineOdometry

    scenario = synthetic_scenario()
    grid, wire_scan, wire_goal = scenario["map"], scenario["scan"], scenario["goal"]
    # The in-process column reads the scene the way the REST server reads the request.
    occ, scan, goal = be.engine_scene(scenario)
    results["server"] = {}
    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(models_dir, data)
        map_id = engine.put_map(occ).map_id
        sid, _ = engine.open_session(map_id, scan, goal, num_samples=64, steps=5, seed=0)
        results["server"]["in-process"] = _measure(
            lambda: engine.plan(map_id, scan, goal, num_samples=64, steps=5),
            lambda: engine.localize(map_id, scan, num_samples=512, steps=10),
            lambda: engine.replan(sid, scan, EngineOdometry(0.0, 0.0, 0.0)),
            repeats,
            replans,
            be._median_ms,
        )
        fallbacks = engine.stats()["requests"]["replan_fallbacks"]
        results["server"]["in-process"]["replan_fallback_fraction"] = fallbacks / replans
        engine.close()
    http_port, grpc_port = _free_port(), _free_port()
    with tempfile.TemporaryDirectory() as data:
        cmd = [
            sys.executable,
            "-m",
            "diffnav_server.cli",
            "--http-port",
            str(http_port),
            "--grpc-port",
            str(grpc_port),
            "--data-dir",
            data,
            "--models-dir",
            str(models_dir),
            "--log-level",
            "warning",
        ]
        server = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, cwd=ROOT)
        try:
            clients = {
                "rest": DiffnavClient(f"http://127.0.0.1:{http_port}", "rest"),
                "grpc": DiffnavClient(f"127.0.0.1:{grpc_port}", "grpc"),
            }
            deadline = time.monotonic() + 120
            while not all(c.ready() for c in clients.values()):
                if server.poll() is not None or time.monotonic() > deadline:
                    raise RuntimeError(
                        f"the server did not become ready: {server.stderr.read().decode()[-2000:]}"
                    )
                time.sleep(0.2)
            for name, client in clients.items():
                remote_id = client.put_map(grid).map_id
                with client.replan_session(
                    remote_id, wire_goal, wire_scan, num_samples=64, steps=5, seed=0
                ) as s:
                    results["server"][name] = _measure(
                        lambda c=client, m=remote_id: c.plan(
                            m, wire_scan, wire_goal, num_samples=64, steps=5
                        ),
                        lambda c=client, m=remote_id: c.localize(m, wire_scan, num_samples=512, steps=10),
                        lambda s=s: s.replan(wire_scan, Odometry(0.0, 0.0, 0.0)),
                        repeats,
                        replans,
                        be._median_ms,
                    )
                client.close()
        finally:
            server.terminate()
            server.wait(timeout=30)


def bench_classical(results: dict, scenes: int = 20, exhaustive_scenes: int = 1) -> None:
    from diffnav_eval.classical import ScanMatcher
    from diffnav_eval.testsets import scenarios

    from diffnav import metrics
    from diffnav.sim.expert import plan_expert

    setup, bnb, full, plan, ok, nodes = [], [], [], [], [], []
    for i, s in enumerate(scenarios("circles", scenes, seed=7)):
        t0 = time.perf_counter()
        matcher = ScanMatcher(s.occupancy)
        t1 = time.perf_counter()
        match = matcher.match(s.scan_noisy)
        t2 = time.perf_counter()
        plan_expert(s.occupancy, s.world, match.pose, s.goal)
        plan.append(time.perf_counter() - t2)
        setup.append(t1 - t0)
        bnb.append(t2 - t1)
        ok.append(bool(metrics.localization_ok(match.pose, s.start, 0.02)))
        if i < exhaustive_scenes:
            reference = matcher.match(s.scan_noisy, exhaustive=True)
            full.append(reference.seconds)
            nodes.append(match.nodes_scored / reference.nodes_scored)
    results["classical"] = {
        "scenes": scenes,
        "setup_ms": float(np.median(setup) * 1000),
        "match_bnb_ms": float(np.median(bnb) * 1000),
        "match_exhaustive_ms": float(np.median(full) * 1000),
        "expert_plan_ms": float(np.median(plan) * 1000),
        "bnb_nodes_fraction": float(np.mean(nodes)),
        "localized_2pct": float(np.mean(ok)),
    }


def _fmt(x, digits: int = 1) -> str:
    return "–" if x is None else f"{x:.{digits}f}"


def _pct(x) -> str:
    return "–" if x is None else f"{100.0 * x:.1f}%"


def server_table(s: dict) -> list[str]:
    local, rest, grpc = (s.get(k, {}) for k in ("in-process", "rest", "grpc"))
    lines = [
        "In-process vs REST vs gRPC: the same requests on the load tester's synthetic scene (a scan "
        "ray-marched on its map, the robot holding still), the server's default engine limits in all "
        f"three columns (in-process, {100 * local.get('replan_fallback_fraction', 0):.0f}% of the "
        "replans fell back to a full plan).",
        "",
        "| operation | in-process engine | REST | gRPC |",
        "|---|---|---|---|",
    ]
    for key, name in (
        ("replan_1x1_p50_ms", "replan 1x1, p50 (ms)"),
        ("replan_1x1_p99_ms", "replan 1x1, p99 (ms)"),
        ("plan_64x5_ms", "plan 64x5 (ms)"),
        ("localize_512x10_ms", "localize 512x10 (ms)"),
    ):
        lines.append(f"| {name} | {_fmt(local.get(key))} | {_fmt(rest.get(key))} | {_fmt(grpc.get(key))} |")
    return lines


def engine_table(e: dict) -> list[str]:
    return [
        "Engine vs eager torch, and dynamic batching (benchmarks/bench_engine.py: replan 1x1 on a blank map"
        " with no jump threshold, so untrained weights time the warm path too):",
        "",
        "| operation | engine (ONNX Runtime) | eager torch |",
        "|---|---|---|",
        f"| replan 1x1, p50 (ms) | {_fmt(e.get('replan_1x1_p50_ms'))} | – |",
        f"| plan 64x5 (ms) | {_fmt(e.get('plan_64x5_ort_ms', e.get('plan_64x5_ms')))} | "
        f"{_fmt(e.get('plan_64x5_torch_ms'))}"
        + (f" (engine x{_fmt(e['ort_vs_torch_speedup'], 2)} faster)" if "ort_vs_torch_speedup" in e else "")
        + " |",
        f"| localize 512x10 (ms) | {_fmt(e.get('localize_512x10_ms'))} | – |",
        "",
        f"32 concurrent replanning sessions ({e.get('batching_scene', 'blank maps, random scan')}):",
        "",
        "| mode | replans/s | fell back to a full plan |",
        "|---|---|---|",
        f"| one graph call per request | {_fmt(e.get('replans_per_s_32_sessions_unbatched'))} | "
        f"{_pct(e.get('replan_fallback_fraction_unbatched'))} |",
        f"| grouped replans (mean {_fmt(e.get('mean_replans_per_group'))} per group) | "
        f"{_fmt(e.get('replans_per_s_32_sessions_batched'))} "
        f"(x{_fmt(e.get('batching_speedup_32_sessions'), 2)}) | "
        f"{_pct(e.get('replan_fallback_fraction_batched'))} |",
    ]


def classical_table(c: dict) -> list[str]:
    return [
        f"Classical baseline, median per scan over {c['scenes']} circle scenes:",
        "",
        "| step | ms |",
        "|---|---|",
        f"| matcher setup (distance field, pooled cost fields) | {_fmt(c['setup_ms'])} |",
        f"| branch-and-bound match + refinement | {_fmt(c['match_bnb_ms'])} |",
        f"| exhaustive match + refinement (same search space) | {_fmt(c['match_exhaustive_ms'])} |",
        f"| expert plan (A* + B-spline) | {_fmt(c['expert_plan_ms'])} |",
        "",
        f"Branch and bound scored {100 * c['bnb_nodes_fraction']:.2f}% of the exhaustive search's nodes; "
        f"{100 * c['localized_2pct']:.0f}% of the scans localized within 2%.",
    ]


def bench_table(results: dict) -> list[str]:
    """The side-by-side tables (markdown) of the sections that ran."""
    lines: list[str] = []
    for key, table in (("server", server_table), ("engine", engine_table), ("classical", classical_table)):
        if key in results:
            lines += [*table(results[key]), ""]
    return lines


def run_bench(
    models_dir: Path | None,
    out_dir: Path,
    sections: tuple[str, ...],
    log=print,
    runs: list[Path] | None = None,
) -> dict:
    be = _bench_engine_module()
    results: dict = {
        "device": f"CPU: {platform.processor() or platform.machine()}, {os.cpu_count()} cores (no GPU)",
        "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
        "load_average": Path("/proc/loadavg").read_text().split()[0]
        if Path("/proc/loadavg").exists()
        else "?",
    }
    bundles = models_dir
    if "engine" in sections:
        log("engine: replan, plan, localize, ORT vs torch, batching (benchmarks/bench_engine.py)")
        bench_engine(models_dir, results, runs)
    if "server" in sections:
        if bundles is None:
            bundles = Path(tempfile.mkdtemp(prefix="diffnav-bench-")) / "models"
            be.export_models(bundles, be.load_models(None))
        log("server: in-process vs REST vs gRPC")
        bench_server(be, bundles, results)
    if "classical" in sections:
        log("classical baseline")
        bench_classical(results)
    results["models"] = str(models_dir) if models_dir else "random-init real-size configs (speed only)"
    out_dir = Path(out_dir)
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "bench.md").write_text(bench_markdown(results))
    (out_dir / "bench.json").write_text(json.dumps(results, indent=1) + "\n")
    return results | {"table": bench_table(results)}


def bench_markdown(results: dict) -> str:
    """reports/bench.md from the results (bench.json re-renders with this alone)."""
    md = [
        "# diffnav benchmarks",
        "",
        f"Device: {results['device']}; 1-minute load average at the start: {results['load_average']} "
        f"(the machine is shared: timings under load are upper bounds). Models: {results['models']}. "
        f"{results['date']}. Regenerate with `diffnav bench`.",
        "",
        *bench_table(results),
    ]
    return "\n".join(md) + "\n"
