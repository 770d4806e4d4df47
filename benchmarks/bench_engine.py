"""Engine speed and memory, in-process on this machine's CPU.

    .venv/bin/python benchmarks/bench_engine.py [--models-dir DIR] [--runs LOC_RUN JOINT_RUN] [--json]

Without --models-dir it exports random-init models of the real-size diffnav.nn configs
(or the trained runs given with --runs) to a temporary directory: speed depends on the
architecture, not on the weights. With both, the engine serves the bundles and the eager
torch comparison runs the runs' models (checked first to compute what the bundle's graph
does). Sections: replan 1x1 on a cached map (p50), plan 64x5,
localize 512x10, ORT engine vs eager torch on the same model (plan 64x5), grouped replans
(one vectorized warm start for all the sessions replanning at once) vs one graph call per
request at 32 concurrent replanning sessions, and resident memory of an
engine with both models and 1,000 cached maps (in a fresh process without torch).
"""

import argparse
import json
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))  # run from a checkout without installing

TARGETS = {  # name -> (target, "<=" or ">=")
    "replan_1x1_p50_ms": (3.0, "<="),
    "plan_64x5_ms": (100.0, "<="),
    "localize_512x10_ms": (80.0, "<="),
    "ort_vs_torch_speedup": (2.0, ">="),
    "batching_speedup_32_sessions": (3.0, ">="),
    "rss_1000_maps_mib": (1024.0, "<="),
}


def _maps(count: int, seed: int = 0, blocks: int = 8):
    """Random 200x200 maps (10 m at 0.05 m) with a few rectangular blocks."""
    from diffnav.maps import OccupancyMap

    rng = np.random.default_rng(seed)
    for _ in range(count):
        grid = np.zeros((200, 200), bool)
        for r, c in rng.integers(0, 180, (blocks, 2)):
            grid[r : r + 20, c : c + 20] = True
        yield OccupancyMap(grid, 0.05, -5.0, -5.0)


def _scan(seed: int = 0):
    from diffnav_server.engine import Scan

    return Scan(np.random.default_rng(seed).uniform(0.5, 4.0, 360))


def _median_ms(fn, repeats: int) -> float:
    fn()  # warm-up
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times) * 1000.0)


def load_models(runs: list[str] | None) -> dict:
    """kind -> (eager torch model, run info): the trained runs, or random-init real-size configs."""
    import torch

    from diffnav.nn import build_model
    from diffnav.train.checkpoint import load_run

    models = {}
    for i, kind in enumerate(("localizer", "joint")):
        if runs:
            model, info = load_run(runs[i])
        else:
            torch.manual_seed(0)
            model, info = build_model(kind).eval(), {}
            with torch.no_grad():
                for p in model.parameters():
                    p.add_(0.02 * torch.randn_like(p))
        models[kind] = (model.eval(), info)
    return models


def export_models(out: Path, models: dict) -> None:
    from diffnav_export.bundle import export_bundle

    for kind, (model, info) in models.items():
        export_bundle(model, info, out / kind, name=kind, version="bench", default=kind == "joint")


def bench_replan(engine, results: dict) -> None:
    """The warm-started loop: 1 sample x 1 step on a cached map.

    The engine runs with no jump threshold on an obstacle-free map, so that untrained models
    (whose warm starts would fail the checks and fall back to full plans) time the warm path.
    """
    from diffnav_server.engine import Odometry, Pose

    map_id = engine.put_map(next(_maps(1, blocks=0))).map_id
    scan = _scan()
    sid, _ = engine.open_session(map_id, scan, Pose(3.0, 3.0, 0.0), num_samples=64, steps=5, seed=0)
    odo = Odometry(0.01, 0.0, 0.0)
    replans = []
    for _ in range(220):
        t = time.perf_counter()
        engine.replan(sid, scan, odo)
        replans.append(time.perf_counter() - t)
    results["replan_1x1_p50_ms"] = float(np.median(replans[20:]) * 1000.0)
    results["replan_1x1_p99_ms"] = float(np.percentile(replans[20:], 99) * 1000.0)
    results["replan_warm_fraction"] = 1.0 - engine.stats()["requests"]["replan_fallbacks"] / len(replans)


def bench_latency(engine, results: dict) -> None:
    from diffnav_server.engine import Pose

    map_id = engine.put_map(next(_maps(1))).map_id
    scan, goal = _scan(), Pose(3.0, 3.0, 0.0)
    results["plan_64x5_ms"] = _median_ms(lambda: engine.plan(map_id, scan, goal, num_samples=64, steps=5), 7)
    results["localize_512x10_ms"] = _median_ms(
        lambda: engine.localize(map_id, scan, num_samples=512, steps=10), 3
    )


def bench_torch(engine, models: dict, results: dict) -> None:
    """Plan 64x5 through the same numpy sampler (the bundle's schedule and solver) and
    the same selection, driven by the eager torch model instead of ORT."""
    import torch
    from diffnav_server.engine import Pose

    from diffnav.diffusion import kde_select, sample, sigma_steps, usable_paths

    torch.set_num_threads(engine.registry.get("joint").denoiser.threads)
    occ = next(_maps(1, seed=1))
    map_id = engine.put_map(occ).map_id
    scan, goal = _scan(1), Pose(3.0, 3.0, 0.0)
    ort_ms = _median_ms(lambda: engine.plan(map_id, scan, goal, num_samples=64, steps=5), 5)
    model = models["joint"][0]
    joint = engine.registry.get("joint")
    enc = engine._encoded(joint, map_id, occ)  # the same raster, frame and conditioning as the engine
    scan_n = engine._model_scan(scan, enc.frame, 64)
    cond = engine._cond(joint, scan_n, enc.frame.to_norm(goal.to_array()), 64)
    sigmas = sigma_steps(5, joint.manifest.schedule.edm())

    def torch_denoiser(features, tcond):
        def denoise(x, sigma, c):
            args = (tcond["scan"], tcond["goal"], tcond["map_index"], *features)
            return model.denoiser(torch.from_numpy(x), torch.from_numpy(sigma), *args).numpy()

        return denoise

    # The same model: one denoiser call of torch and of the engine's graph agree.
    x = np.random.default_rng(2).uniform(-1.0, 1.0, (64, 32, 3)).astype(np.float32)
    sigma = np.full(64, 0.3, np.float32)
    with torch.inference_mode():
        features = model.encoder(torch.from_numpy(enc.raster.astype(np.float32))[None, None])
        expected = torch_denoiser(features, {k: torch.from_numpy(v) for k, v in cond.items()})(x, sigma, cond)
    got = engine._denoiser(joint, enc.features, enc.key, batched=False)(x, sigma, cond)
    diff = np.abs(got - expected)
    diff[..., 2] = np.minimum(diff[..., 2], 2 * np.pi - diff[..., 2])
    if diff.max() > 1e-3:
        raise SystemExit(f"the torch run is not the bundle's model: outputs differ by {diff.max():.3g}")

    def torch_plan():
        with torch.inference_mode():
            features = model.encoder(torch.from_numpy(enc.raster.astype(np.float32))[None, None])
            denoise = torch_denoiser(features, {k: torch.from_numpy(v) for k, v in cond.items()})
            rng = np.random.default_rng(0)
            sampler = joint.manifest.sampler
            x = sample(denoise, cond, (64, 32, 3), sigmas, rng, sampler.solver_for(5))
            kde_select(x[:, 0], usable_paths(x, enc.raster))

    torch_ms = _median_ms(torch_plan, 5)
    results["plan_64x5_ort_ms"], results["plan_64x5_torch_ms"] = ort_ms, torch_ms
    results["ort_vs_torch_speedup"] = torch_ms / ort_ms


def engine_scene(scene: dict):
    """A wire scene (map, scan, goal: the load tester's `synthetic_scenario()`) read the way the
    REST server reads a request: (OccupancyMap, Scan, goal Pose)."""
    from diffnav_server import schemas
    from diffnav_server.engine import Pose
    from diffnav_server.service import engine_scan, occupancy_map

    occ = occupancy_map(schemas.OccupancyGridMap(**scene["map"]))
    return occ, engine_scan(schemas.Scan(**scene["scan"])), Pose(**scene["goal"])


def _load_tester_scene():
    """The load tester's synthetic scene (a scan ray-marched on its map): what a robot holding still
    on that map sends; sessions open with the contract's plan (64 samples x 5 steps).
    (maps, scan, goal, odometry, opening plan)"""
    from diffnav_client.load import synthetic_scenario
    from diffnav_server.engine import Odometry

    occ, scan, goal = engine_scene(synthetic_scenario())
    return [occ], scan, goal, Odometry(0.0, 0.0, 0.0), {"num_samples": 64, "steps": 5}


def _blank_scene():
    """Four obstacle-free maps, a random scan and a small motion: untrained weights' warm starts
    pass the checks there (with no jump threshold), so they time the warm path too; the rare
    fallbacks are small plans (8 samples x 2 steps)."""
    from diffnav_server.engine import Odometry, Pose

    motion, opening = Odometry(0.01, 0.0, 0.0), {"num_samples": 8, "steps": 2}
    return list(_maps(4, seed=2, blocks=0)), _scan(2), Pose(3.0, 3.0, 0.0), motion, opening


def _session_throughput(engine, scene, sessions: int, seconds: float) -> float:
    maps, scan, goal, odometry, opening = scene
    ids = [engine.put_map(m).map_id for m in maps]
    ids = [engine.open_session(ids[i % len(ids)], scan, goal, seed=i, **opening)[0] for i in range(sessions)]
    counts = [0] * sessions
    stop = time.perf_counter() + seconds
    start = threading.Barrier(sessions)

    def robot(i):
        start.wait()
        while time.perf_counter() < stop:
            engine.replan(ids[i], scan, odometry)
            counts[i] += 1

    threads = [threading.Thread(target=robot, args=(i,)) for i in range(sessions)]
    for t in threads:
        t.start()
    for t in threads:
        t.join()
    return sum(counts) / seconds


def bench_batching(models_dir: Path, threads: int | None, trained: bool, results: dict) -> None:
    """Replan throughput of 32 robots (threads), each with its own session: on the load tester's
    scene with trained weights, on blank maps with random-init ones (_blank_scene)."""
    from diffnav_server.engine import Engine

    scene = _load_tester_scene() if trained else _blank_scene()
    results["batching_scene"] = "load tester's scene" if trained else "blank maps, random scan"
    for name, batching in (("unbatched", False), ("batched", True)):
        with tempfile.TemporaryDirectory() as data:
            limits = {} if trained else {"jump_threshold": 1e9}  # trained: the server's defaults
            engine = Engine.from_dirs(
                models_dir, data, batching=batching, max_sessions=64, threads=threads, **limits
            )
            results[f"replans_per_s_32_sessions_{name}"] = _session_throughput(engine, scene, 32, 4.0)
            stats = engine.stats()
            results[f"replan_fallback_fraction_{name}"] = (
                stats["requests"]["replan_fallbacks"] / stats["requests"]["replan"]
            )
            if batching:
                groups = stats["replan_groups"]
                results["mean_replans_per_group"] = groups["requests"] / max(groups["groups"], 1)
            engine.close()
    results["batching_speedup_32_sessions"] = (
        results["replans_per_s_32_sessions_batched"] / results["replans_per_s_32_sessions_unbatched"]
    )


def memory_child(models_dir: str) -> None:
    """Run in a fresh interpreter: an engine with both models and 1,000 maps encoded for each."""
    from diffnav_server.engine import Engine

    with tempfile.TemporaryDirectory() as data:
        engine = Engine.from_dirs(Path(models_dir), data)
        scan = _scan()
        for occ in _maps(1000, seed=3):
            map_id = engine.put_map(occ).map_id
            for model in ("localizer", "joint"):
                engine.localize(map_id, scan, num_samples=1, steps=1, model=model)
        stats = engine.stats()
        status = Path("/proc/self/status").read_text().splitlines()
        rss_kib = next(int(line.split()[1]) for line in status if line.startswith("VmRSS"))
        print(
            json.dumps(
                {
                    "rss_1000_maps_mib": rss_kib / 1024.0,
                    "cached_encodings": stats["map_cache"]["entries"],
                    "cache_mib": stats["map_cache"]["bytes"] / 2**20,
                    "torch_imported": "torch" in sys.modules,
                }
            )
        )
        engine.close()


def memory(models_dir: Path, results: dict) -> None:
    child = subprocess.run(
        [sys.executable, __file__, "--memory-child", str(models_dir)],
        capture_output=True,
        text=True,
        check=True,
    )
    results.update(json.loads(child.stdout.strip().splitlines()[-1]))


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models-dir", type=Path, help="bundles to use (eager torch only with --runs)")
    parser.add_argument("--runs", nargs=2, metavar=("LOC_RUN", "JOINT_RUN"), help="trained runs to export")
    parser.add_argument("--threads", type=int, default=None, help="intra-op threads per graph")
    parser.add_argument("--json", action="store_true")
    parser.add_argument("--memory-child", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.memory_child:
        return memory_child(args.memory_child)

    from diffnav_server.engine import Engine

    results: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        models_dir, models = args.models_dir, None
        if models_dir is None or args.runs:
            models = load_models(args.runs)
        if models_dir is None:
            models_dir = Path(tmp) / "models"
            export_models(models_dir, models)
        results["models"] = (
            "bundles in " + str(args.models_dir)
            if args.models_dir
            else ("trained runs" if args.runs else "random-init real-size configs")
        ) + (" (eager torch: the runs)" if args.models_dir and args.runs else "")
        sections = {}

        def timed(name, fn, *fn_args):
            t = time.perf_counter()
            fn(*fn_args)
            sections[name] = round(time.perf_counter() - t, 1)

        with tempfile.TemporaryDirectory() as data:
            engine = Engine.from_dirs(models_dir, data, threads=args.threads, jump_threshold=1e9)
            results["parameters"] = {m.ref: m.manifest.parameters["total"] for m in engine.registry.all()}
            timed("replan", bench_replan, engine, results)
            timed("latency", bench_latency, engine, results)
            if models is not None:
                timed("torch", bench_torch, engine, models, results)
            engine.close()
        trained = args.models_dir is not None or args.runs is not None
        timed("batching", bench_batching, models_dir, args.threads, trained, results)
        timed("memory", memory, models_dir, results)
        results["section_seconds"] = sections
        results["load_average"] = Path("/proc/loadavg").read_text().split()[:3]
    if args.json:
        print(json.dumps(results, indent=2))
        return
    for key, value in results.items():
        target = TARGETS.get(key)
        verdict = ""
        if target is not None:
            ok = value <= target[0] if target[1] == "<=" else value >= target[0]
            verdict = f"  (target {target[1]} {target[0]:g}: {'met' if ok else 'NOT met'})"
        shown = f"{value:.2f}" if isinstance(value, float) else value
        print(f"{key:34s} {shown}{verdict}")


if __name__ == "__main__":
    main()
