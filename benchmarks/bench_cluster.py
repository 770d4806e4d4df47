"""One process against Ray Serve replicas, side by side in one run, on the same machine and scene.

    .venv/bin/python benchmarks/bench_cluster.py [--replicas 2] [--duration 10] [--json]

Sections:
1. the engine in this process, no transport at all: `--streams` sessions replanned by one thread
   each (grouped warm starts) and by one thread per core -> replans/s, the better of the two being
   the engine's figure that the servers' `share_of_engine` divides by;
2. `diffnav serve` (one process) and `diffnav serve --replicas N`, each in turn:
   - sequential replans of one session: REST over one keep-alive connection (a plain HTTP/1.1
     client, and the SDK), and one gRPC stream (p50 round trip);
   - closed-loop gRPC Replan streams at each of `--streams` (diffnav-load's own loop), spread over
     `--stream-maps` maps -> replans/s, p50, p99, errors;
   - the map cache under load: `--maps` maps, `--hit-clients` REST clients localizing on maps
     drawn at random for `--duration` s -> the encoded-map cache's hit rate (the engines' own
     counters, summed over replicas, as /metrics reads them).
The servers and this process share the machine's cores, as a client on the same host would.
"""

import argparse
import asyncio
import http.client
import json
import os
import sys
import tempfile
import threading
import time
from pathlib import Path
from urllib.parse import urlsplit

import httpx
import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))  # cluster.helpers.Server: the tests' server launcher


def engine_replans_per_s(models_dir: Path, scene: dict, streams: int, duration: float, workers: int) -> float:
    """Replans/s of `streams` sessions straight on an in-process Engine, replanned by `workers`
    threads (each its share of the sessions in turn): one thread per session groups the most warm
    starts, but 32 busy Python threads also queue for the GIL; a thread per core does not."""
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
            count, stop = [0] * workers, threading.Event()

            def loop(k: int) -> None:
                mine = sids[k::workers]
                while not stop.is_set():
                    for sid in mine:
                        engine.replan(sid, scan)
                        count[k] += 1

            threads = [threading.Thread(target=loop, args=(k,)) for k in range(workers)]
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


def p50_ms(call, reps: int, warmup: int = 30) -> float:
    """p50 round trip of `call()` in ms, after `warmup` unmeasured calls."""
    for _ in range(warmup):
        call()
    trips = []
    for _ in range(reps):
        t0 = time.perf_counter()
        call()
        trips.append((time.perf_counter() - t0) * 1e3)
    return float(np.median(trips))


def keepalive_p50(base_url: str, path: str, body: dict, reps: int) -> float:
    """p50 round trip (ms) of POSTs on one kept-alive connection, each request sent in one write
    as curl or wrk send it (http.client joins headers and body). httpx, the SDK's transport,
    writes headers and body apart: on loopback that cost 0.5-1.5 ms a request here (the server wakes
    twice), which is the client's time, not the server's."""
    url = urlsplit(base_url)
    data, headers = json.dumps(body).encode(), {"Content-Type": "application/json"}
    connection = http.client.HTTPConnection(url.hostname, url.port, timeout=30)

    def post() -> None:
        connection.request("POST", path, body=data, headers=headers)
        response = connection.getresponse()
        json.loads(response.read())
        assert response.status == 200, response.status

    try:
        return p50_ms(post, reps)
    finally:
        connection.close()


def sequential_p50(server, scene: dict, reps: int) -> dict:
    """p50 of one session's replans: REST over one keep-alive connection (a plain HTTP/1.1
    client, and the SDK), and one gRPC stream (the SDK)."""
    from diffnav_client import DiffnavClient

    out = {}
    with DiffnavClient(server.url) as rest:
        map_id = rest.put_map(scene["map"]).map_id
        with rest.replan_session(map_id, scene["goal"], scene["scan"], num_samples=64) as session:
            path = f"/v1/sessions/{session.session_id}/replan"
            body = {"scan": scene["scan"]}
            out["rest_replan_keepalive_p50_ms"] = keepalive_p50(server.url, path, body, reps)
            out["rest_replan_sdk_p50_ms"] = p50_ms(lambda: session.replan(scene["scan"]), reps)
    with (
        DiffnavClient(server.grpc, transport="grpc") as client,
        client.replan_session(map_id, scene["goal"], scene["scan"], num_samples=64) as session,
    ):
        out["grpc_replan_stream_p50_ms"] = p50_ms(lambda: session.replan(scene["scan"]), reps)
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
    # 300: a shared VM slows by a third for a second at a time; 100 replans (0.4 s) fall inside
    # one such stretch or not, and their p50 with it.
    parser.add_argument("--reps", type=int, default=300, help="sequential replans per p50")
    parser.add_argument("--json", action="store_true")
    args = parser.parse_args()
    args.streams = [int(s) for s in args.streams.split(",")]

    from cluster.helpers import Server
    from diffnav_client.load import synthetic_scenario

    scene = synthetic_scenario()
    figures: dict = {"engine_in_process": {}}
    cores = os.cpu_count() or 1
    for n in args.streams:
        harnesses = {"thread_per_session": n, "thread_per_core": cores}
        measured = {
            name: engine_replans_per_s(args.models_dir, scene, n, args.duration, workers)
            for name, workers in harnesses.items()
        }
        figures["engine_in_process"][f"{n}_streams"] = measured
        figures["engine_in_process"][f"{n}_streams_replans_per_s"] = max(measured.values())  # the best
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
