"""Soak: robots replanning for a long time against one server; errors and resident memory over time
(issue 18's target: 32 robots for 10 minutes, 0 errors, resident memory growth < 10%). Not in CI.

    .venv/bin/python benchmarks/soak.py [--robots 32] [--minutes 10] [--period 0.2] [--json]
    .venv/bin/python benchmarks/soak.py --url http://HOST:8000 --grpc-url HOST:50051 --pid PID

Without --url it starts `diffnav serve` on the bundled models. Half the robots replan over gRPC
streams, half over REST sessions, each every --period seconds with a little odometry; every
--new-goal-s (+-50%) each robot closes its session and opens a new one (session churn), and each robot
also posts a fresh map and plans on it now and then (map churn). The server's resident memory
(/proc/PID/status VmRSS) is sampled every few seconds while the robots run; growth is measured from
the end of the first fifth (the warm-up: the map and scan-model caches fill to their byte bounds) to
the last sample, and the slope over the second half (MiB per minute) shows growth that goes on.
"""

import argparse
import asyncio
import json
import sys
import tempfile
import time
from collections import Counter
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests" / "server"))  # ServerProcess: the test suite's server launcher

STILL = {"dx": 0.01, "dy": 0.0, "dtheta": 0.0}
SESSION = {"num_samples": 64, "steps": 5}


def rss_mib(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmRSS for pid {pid}")


async def robot(k, client, scene, map_id, args, until, out):
    """One robot: replans at its period, a new session every --new-goal-s, a map now and then."""
    from diffnav_client import DiffnavError
    from diffnav_client.maps import occupancy_grid

    rng = np.random.default_rng(k)
    await asyncio.sleep(k * args.ramp_s / args.robots)  # robots come online one after another
    while time.perf_counter() < until:
        lifetime = args.new_goal_s * rng.uniform(0.5, 1.5)  # robots do not all get new goals at once
        try:
            async with client.replan_session(map_id, scene["goal"], scene["scan"], **SESSION) as session:
                opened = time.perf_counter()
                while time.perf_counter() < min(until, opened + lifetime):
                    t0 = time.perf_counter()
                    await session.replan(scene["scan"], STILL)
                    out["replan_s"].append(time.perf_counter() - t0)
                    await asyncio.sleep(max(0.0, args.period - (time.perf_counter() - t0)))
            out["sessions"] += 1
            if not args.map_churn or time.perf_counter() >= until:
                continue
            # map churn: a fresh map (new content id), one plan on it, then gone again
            grid = occupancy_grid(rng.random((48, 48)) < 0.1, 0.05)
            fresh = (await client.put_map(grid)).map_id
            await client.plan(fresh, scene["scan"], scene["goal"], num_samples=16, steps=3)
            await client.delete_map(fresh)
            out["maps"] += 1
        except DiffnavError as e:
            out["errors"][f"{e.status} {e.code}"] += 1
            out["first_errors"] = (out.get("first_errors") or [])[:4] + [f"{e.status} {e.message}"]
            await asyncio.sleep(e.retry_after or args.period)  # as a robot would
        except Exception as e:  # a transport failure counts against the server
            out["errors"][type(e).__name__] += 1
            await asyncio.sleep(args.period)


async def sample_rss(pid, until, every, out):
    start = time.perf_counter()
    while time.perf_counter() < until:
        out["rss"].append((round(time.perf_counter() - start, 1), round(rss_mib(pid), 1)))
        await asyncio.sleep(every)


async def soak(args, url: str, grpc_url: str, pid: int) -> dict:
    from diffnav_client import AsyncDiffnavClient
    from diffnav_client.load import synthetic_scenario

    scene = synthetic_scenario()
    out = {"replan_s": [], "errors": Counter(), "rss": [], "sessions": 0, "maps": 0}
    async with (
        AsyncDiffnavClient(url, timeout=60) as rest,
        AsyncDiffnavClient(grpc_url, transport="grpc", timeout=60) as over_grpc,
    ):
        map_id = (await rest.put_map(scene["map"])).map_id
        until = time.perf_counter() + args.minutes * 60
        await asyncio.gather(
            sample_rss(pid, until, args.rss_every, out),
            *(
                robot(k, over_grpc if k % 2 == 0 else rest, scene, map_id, args, until, out)
                for k in range(args.robots)
            ),
        )
    rss = out["rss"]
    warm = next(m for t, m in rss if t >= args.minutes * 12)  # after the first fifth
    half = np.asarray([(t, m) for t, m in rss if t >= args.minutes * 30])  # (K, 2) the second half
    replans = np.asarray(out["replan_s"])
    return {
        "robots": args.robots,
        "minutes": args.minutes,
        "replans": len(replans),
        "replans_per_s": round(len(replans) / (args.minutes * 60), 1),
        "replan_ms": {f"p{q}": round(float(np.percentile(replans, q)) * 1e3, 1) for q in (50, 99)}
        | {"max": round(float(replans.max()) * 1e3, 1)},
        "sessions_closed": out["sessions"],
        "maps_posted_and_deleted": out["maps"],
        "errors": dict(out["errors"]),
        "first_errors": out.get("first_errors", []),
        "rss_mib_start": rss[0][1],
        "rss_mib_warm": warm,
        "rss_mib_end": rss[-1][1],
        "rss_mib_max": max(m for _, m in rss),
        "rss_growth_pct": round(100 * (rss[-1][1] / warm - 1), 2),
        "rss_mib_per_min_second_half": round(float(np.polyfit(half[:, 0] / 60, half[:, 1], 1)[0]), 2),
        "rss_samples": rss,
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", help="REST base URL of a running server (default: start one)")
    p.add_argument("--grpc-url", help="its gRPC host:port")
    p.add_argument("--pid", type=int, help="its process id (for resident memory)")
    p.add_argument("--models-dir", type=Path, default=ROOT / "models")
    p.add_argument("--robots", type=int, default=32)
    p.add_argument("--minutes", type=float, default=10.0)
    p.add_argument("--period", type=float, default=0.2, help="seconds between a robot's replans")
    p.add_argument("--new-goal-s", type=float, default=30.0, help="seconds a session lives before a new one")
    p.add_argument("--no-map-churn", dest="map_churn", action="store_false", help="robots only replan")
    p.add_argument("--ramp-s", type=float, default=5.0, help="seconds over which the robots start")
    p.add_argument("--rss-every", type=float, default=5.0, help="seconds between memory samples")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    if args.url is not None:
        if args.grpc_url is None or args.pid is None:
            p.error("--url needs --grpc-url and --pid")
        figures = asyncio.run(soak(args, args.url, args.grpc_url, args.pid))
    else:
        from conftest import ServerProcess

        with tempfile.TemporaryDirectory() as tmp:
            server = ServerProcess(args.models_dir, Path(tmp) / "data", ("--log-level", "warning")).start()
            try:
                figures = asyncio.run(soak(args, server.url, server.grpc, server.process.pid))
            finally:
                server.stop()
    figures["pass"] = not figures["errors"] and figures["rss_growth_pct"] < 10.0
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for name, value in figures.items():
            print(f"{name:24} {value}")
    return 0 if figures["pass"] else 1


if __name__ == "__main__":
    sys.exit(main())
