"""One process against Ray Serve replicas, side by side in one run, on the same machine and scene.

    .venv/bin/python benchmarks/bench_cluster.py [--replicas 2] [--duration 10] [--json]

Sections:
1. the engine in this process: `--streams` threads, each replanning its own session (grouped
   warm starts, the engine's best case: no transport at all) -> replans/s;
2. `diffnav serve` (one process) and `diffnav serve --replicas N`, each in turn:
   - sequential replans of one session: REST over one keep-alive connection, and one gRPC stream
     (p50 round trip);
   - closed-loop gRPC Replan streams at each of `--streams` (diffnav-load's own loop), spread over
     `--stream-maps` maps -> replans/s, p50, p99, errors;
   - the map cache under load: `--maps` maps, `--hit-clients` REST clients localizing on maps
     drawn at random for `--duration` s -> the encoded-map cache's hit rate (the engines' own
     counters, summed over replicas, as /metrics reads them).
The servers and this process share the machine's cores, as a client on the same host would.
"""

import argparse
import asyncio
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # cluster.helpers.Server: the tests' server launcher


def engine_replans_per_s(models_dir: Path, scene: dict, streams: int, duration: float) -> float:
    """Replans/s of `streams` threads on their own sessions, straight on an in-process Engine."""
    from bench_engine import engine_scene  # benchmarks/, beside this script
    from diffnav_server.engine import Engine

    occ, scan, goal = engine_scene(scene)
    with tempfile.TemporaryDirectory() as data_dir:
        engine = Engine.from_dirs(models_dir, Path(data_dir), max_sessions=streams + 8)
        try:
            map_id = engine.put_map(occ).map_id
            sids = [engine.open_session(map_id, scan, goal, seed=k)[0] for k in range(streams)]
            for sid in sids:
                engine.replan(sid, scan)
            count, stop = [0] * streams, threading.Event()

            def loop(k: int) -> None:
                while not stop.is_set():
                    engine.replan(sids[k], scan)
                    count[k] += 1

            threads = [threading.Thread(target=loop, args=(k,)) for k in range(streams)]
            for t in threads:
                t.start()
            time.sleep(1.0)  # warm
            start, before = time.perf_counter(), sum(count)
            time.sleep(duration)
            done, seconds = sum(count) - before, time.perf_counter() - start
            stop.set()
            for t in threads:
                t.join()
        finally:
            engine.close()
    return done / seconds


def sequential_p50(server, scene: dict, reps: int) -> dict:
    """p50 of one session's replans: REST over one keep-alive connection, and one gRPC stream."""
    from diffnav_client import DiffnavClient

    out = {}
    with DiffnavClient(server.url) as rest:
        map_id = rest.put_map(scene["map"]).map_id
    with httpx.Client(base_url=server.url, timeout=30) as http:  # one connection, kept alive
        body = {"map_id": map_id, "scan": scene["scan"], "goal": scene["goal"], "num_samples": 64}
        sid = http.post("/v1/sessions", json=body).json()["session_id"]
        step = {"scan": scene["scan"]}
        trips = []
        for k in range(reps + 5):
            t0 = time.perf_counter()
            assert http.post(f"/v1/sessions/{sid}/replan", json=step).status_code == 200
            if k >= 5:
                trips.append((time.perf_counter() - t0) * 1e3)
        out["rest_replan_keepalive_p50_ms"] = float(np.median(trips))
        http.delete(f"/v1/sessions/{sid}")
    with (
        DiffnavClient(server.grpc, transport="grpc") as client,
        client.replan_session(map_id, scene["goal"], scene["scan"], num_samples=64) as session,
    ):
        trips = []
        for k in range(reps + 5):
            t0 = time.perf_counter()
            session.replan(scene["scan"])
            if k >= 5:
                trips.append((time.perf_counter() - t0) * 1e3)
    out["grpc_replan_stream_p50_ms"] = float(np.median(trips))
    return out


def streams_level(server, streams: int, maps: int, duration: float) -> dict:
    """`streams` closed-loop gRPC Replan streams (diffnav-load's own loop), spread over `maps`
    maps (a fleet is on several maps; with one, map affinity keeps every stream on one replica)."""
    from diffnav_client.load import parse_args, run_level, synthetic_scenario

    args = parse_args(
        ["--url", server.url, "--grpc-url", server.grpc, "--transport", "grpc", "--op", "replan"]
        + ["--num-samples", "64", "--duration", str(duration), "--max-in-flight", str(streams)]
    )
    scenes = [synthetic_scenario(resolution=0.05 + 0.001 * k) for k in range(maps)]
    shares = [streams // maps + (k < streams % maps) for k in range(maps)]

    async def levels():
        return await asyncio.gather(
            *(run_level(args, sc, n, None) for sc, n in zip(scenes, shares, strict=True))
        )

    results = asyncio.run(levels())
    return {
        "maps": maps,
        "replans_per_s": sum(r.throughput for r in results),
        "p50_ms": float(np.mean([r.latency_ms.get("p50", np.nan) for r in results])),
        "p99_ms": max(r.latency_ms.get("p99", np.nan) for r in results),
        "errors": sum(sum(r.errors.values()) for r in results),
    }


def engine_metric(url: str, name: str) -> float:
    for line in httpx.get(url + "/metrics", timeout=30).text.splitlines():
        if line.startswith(f"diffnav_engine_{name} "):
            return float(line.split()[1])
    return 0.0


def cache_under_load(server, maps: int, clients: int, duration: float) -> dict:
    """`clients` REST clients localizing (16 samples x 2 steps) on `maps` maps at random."""
    from diffnav_client.load import synthetic_scenario

    scenes = [synthetic_scenario(resolution=0.05 + 0.001 * k) for k in range(maps)]
    with httpx.Client(base_url=server.url, timeout=60) as http:
        ids = [http.post("/v1/maps", json=s["map"]).json()["map_id"] for s in scenes]
    hits0, misses0 = (
        engine_metric(server.url, "map_cache_hits"),
        engine_metric(server.url, "map_cache_misses"),
    )
    stop, answered, errors = threading.Event(), [0] * clients, [0] * clients

    def client(k: int) -> None:
        rng = np.random.default_rng(k)
        with httpx.Client(base_url=server.url, timeout=60) as http:
            while not stop.is_set():
                m = int(rng.integers(maps))
                body = {"map_id": ids[m], "scan": scenes[m]["scan"], "num_samples": 16, "steps": 2}
                ok = http.post("/v1/localize", json=body).status_code == 200
                answered[k] += ok
                errors[k] += not ok

    threads = [threading.Thread(target=client, args=(k,)) for k in range(clients)]
    for t in threads:
        t.start()
    time.sleep(duration)
    stop.set()
    for t in threads:
        t.join()
    time.sleep(1.0)  # the replicas report their counters every 0.5 s
    hits = engine_metric(server.url, "map_cache_hits") - hits0
    misses = engine_metric(server.url, "map_cache_misses") - misses0
    listed = httpx.get(server.url + "/v1/cluster").json()["replicas"]
    return {
        "maps": maps,
        "localizes": sum(answered),
        "errors": sum(errors),
        "hit_rate": hits / max(1.0, hits + misses),
        "maps_cached_per_replica": [r["maps_cached"] for r in listed],
    }


def serve_figures(server, scene, args) -> dict:
    figures = sequential_p50(server, scene, args.reps)
    for n in args.streams:
        figures[f"grpc_{n}_streams"] = streams_level(server, n, args.stream_maps, args.duration)
    figures["cache"] = cache_under_load(server, args.maps, args.hit_clients, args.duration)
    return figures


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--models-dir", type=Path, default=ROOT / "models")
    parser.add_argument("--replicas", type=int, default=2)
    parser.add_argument("--duration", type=float, default=10.0, help="seconds per load level")
    parser.add_argument("--streams", default="32,128", help="comma-separated gRPC stream counts")
    parser.add_argument("--maps", type=int, default=16, help="maps of the cache-under-load section")
    parser.add_argument("--stream-maps", type=int, default=4, help="maps the gRPC streams are spread over")
    parser.add_argument("--hit-clients", type=int, default=16)
    parser.add_argument("--reps", type=int, default=100, help="sequential replans per p50")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    args.streams = [int(s) for s in args.streams.split(",")]

    from cluster.helpers import Server
    from diffnav_client.load import synthetic_scenario

    scene = synthetic_scenario()
    figures: dict = {"engine_in_process": {}}
    for n in args.streams:
        figures["engine_in_process"][f"{n}_streams_replans_per_s"] = engine_replans_per_s(
            args.models_dir, scene, n, args.duration
        )
    # a gRPC thread per stream; every stream's replan in flight at once (the default bound is 64)
    n = str(max(args.streams) + 32)
    workers = ("--grpc-workers", n, "--max-in-flight", n, "--max-sessions", "1024")
    replicas = (*workers, "--replicas", str(args.replicas))
    configs = {"one_process": workers, f"replicas_{args.replicas}": replicas}
    for name, extra in configs.items():
        with tempfile.TemporaryDirectory() as tmp:
            server = Server(args.models_dir, Path(tmp) / "data", ("--log-level", "warning", *extra)).start()
            try:
                figures[name] = serve_figures(server, scene, args)
            finally:
                server.stop()
    for n in args.streams:
        engine = figures["engine_in_process"][f"{n}_streams_replans_per_s"]
        for name in configs:
            level = figures[name][f"grpc_{n}_streams"]
            level["share_of_engine"] = level["replans_per_s"] / engine
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        print(json.dumps(figures, indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
