"""Simulator speed: scenarios/s with the expert planner on 2 workers, and batched LIDAR scans/s.

Targets (issue 2): >= 50 scenarios/s on 2 workers (100k scenes in under an hour) and
>= 10,000 scans/s batched on one core. Run: `.venv/bin/python benchmarks/bench_sim.py`.
The machine is shared, so besides wall-clock rates it reports rates by CPU time (what the
same work gives on idle cores).
"""

import argparse
import json
import os
import resource
import tempfile
import time

import numpy as np

from diffnav.sim.dataset import generate
from diffnav.sim.lidar import raycast
from diffnav.sim.scenario import sample_free_pose
from diffnav.sim.worlds import rasterize, sample_world


def _cpu_seconds() -> float:
    """User + system CPU time of this process and its finished children."""
    own, children = resource.getrusage(resource.RUSAGE_SELF), resource.getrusage(resource.RUSAGE_CHILDREN)
    return own.ru_utime + own.ru_stime + children.ru_utime + children.ru_stime


def bench_scenarios(kind: str, count: int, workers: int) -> dict:
    """Generate a dataset into a temporary directory (shards written to disk, as in real use)."""
    with tempfile.TemporaryDirectory() as out:
        cpu0, t0 = _cpu_seconds(), time.perf_counter()
        meta = generate(
            kind, count, seed=0, out=out, workers=workers, shard_size=max(1, count // 8), progress=False
        )
        seconds, cpu = time.perf_counter() - t0, _cpu_seconds() - cpu0
    return {
        "scenarios_per_s": count / seconds,
        "scenarios_per_s_by_cpu": count / cpu * workers,
        "seconds": seconds,
        "cpu_seconds": cpu,
        "attempts": sum(s["attempts"] for s in meta["shards"].values()),
        "discarded": meta["discarded"],
    }


def bench_raycast(maps: int, poses_per_map: int, repeats: int) -> dict:
    """The localizer trainer's batch: `maps` rasters x `poses_per_map` free poses, 64 rays each."""
    rng = np.random.default_rng(0)
    occ = np.stack([rasterize(sample_world("circles", rng)) for _ in range(maps)])  # (M, 64, 64)
    poses = sample_free_pose(occ, rng, n=poses_per_map).reshape(-1, 3)  # (M * P, 3)
    map_index = np.repeat(np.arange(maps), poses_per_map)
    raycast(occ, poses, map_index=map_index)  # warm-up
    t0, cpu0 = time.perf_counter(), time.process_time()
    for _ in range(repeats):
        raycast(occ, poses, map_index=map_index)
    seconds, cpu = time.perf_counter() - t0, time.process_time() - cpu0
    scans = repeats * len(poses)
    return {
        "scans_per_s": scans / seconds,
        "scans_per_s_by_cpu": scans / cpu,
        "batch": len(poses),
        "seconds": seconds,
    }


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--kind", default="circles")
    parser.add_argument("--count", type=int, default=400, help="scenarios to generate")
    parser.add_argument("--workers", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=20, help="raycast batches to time")
    args = parser.parse_args()
    scenarios = bench_scenarios(args.kind, args.count, args.workers)
    scans = bench_raycast(64, 8, args.repeats)
    load = os.getloadavg()[0]
    print(json.dumps({"load_average_1min": load, "scenarios": scenarios, "raycast": scans}, indent=2))
    print(f"load average {load:.1f} on {os.cpu_count()} cores")
    rate, by_cpu = scenarios["scenarios_per_s"], scenarios["scenarios_per_s_by_cpu"]
    print(f"scenarios/s ({args.kind}, {args.workers} workers): {rate:.1f} wall, {by_cpu:.1f} by CPU (>= 50)")
    rate, by_cpu = scans["scans_per_s"], scans["scans_per_s_by_cpu"]
    print(
        f"raycast scans/s (batch {scans['batch']}, 1 core): {rate:.0f} wall, {by_cpu:.0f} by CPU (>= 10000)"
    )


if __name__ == "__main__":
    main()
