"""Overload against a live server: every answer in time or refused at once with Retry-After, sessions
kept fast, and normal answers right after (issue 18's target: 64 clients of 256 x 15 plans, every
answer within 10 s or a 503/429 with Retry-After).

    .venv/bin/python benchmarks/overload.py [--clients 64] [--duration 30] [--robots 4] [--json]
    .venv/bin/python benchmarks/overload.py --url http://HOST:8000 --grpc-url HOST:50051  # a running one

Without --url it starts `diffnav serve` on the bundled models (tests/server/conftest.ServerProcess).
Each client sends plans in a closed loop; refused, it waits what Retry-After says unless
--ignore-retry-after (a hostile client that retries at once). Meanwhile `--robots` gRPC replan
streams run at their own pace, to show sessions keep their priority. After the load: a few plans
one at a time, which must be answered as usual.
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

TARGET_S = 10.0


def percentiles(values: list[float]) -> dict:
    if not values:
        return {}
    a = np.asarray(values)
    return {f"p{q}": round(float(np.percentile(a, q)), 3) for q in (50, 95, 99)} | {
        "max": round(float(a.max()), 3),
        "n": len(values),
    }


async def plan_client(client, map_id, scene, plan, until, ignore_retry_after, out):
    from diffnav_client import DiffnavError

    while time.perf_counter() < until:
        t0 = time.perf_counter()
        try:
            await client.plan(map_id, scene["scan"], scene["goal"], **plan)
            out["answered"].append(time.perf_counter() - t0)
        except DiffnavError as e:
            seconds = time.perf_counter() - t0
            if e.status in (429, 503) and e.retry_after is not None:
                out["refused"].append(seconds)
                out["retry_after"].append(e.retry_after)
                if not ignore_retry_after:
                    await asyncio.sleep(min(e.retry_after, max(0.0, until - time.perf_counter())))
            else:
                out["errors"][f"{e.status} {e.code}"] += 1
        except Exception as e:  # a transport failure counts against the server
            out["errors"][type(e).__name__] += 1


async def robot(client, map_id, scene, until, period_s, out):
    """One robot: a replan stream at `period_s`, its latency recorded."""
    from diffnav_client import DiffnavError

    while time.perf_counter() < until:
        try:
            async with client.replan_session(
                map_id, scene["goal"], scene["scan"], num_samples=64, steps=5
            ) as session:
                while time.perf_counter() < until:
                    t0 = time.perf_counter()
                    await session.replan(scene["scan"], {"dx": 0.0, "dy": 0.0, "dtheta": 0.0})
                    out["replans"].append(time.perf_counter() - t0)
                    await asyncio.sleep(max(0.0, period_s - (time.perf_counter() - t0)))
        except DiffnavError as e:
            if e.retry_after is None:
                out["replan_errors"][f"{e.status} {e.code}"] += 1
                return
            out["session_opens_refused"] += 1  # the open queues (ahead of plans); replans never do
            await asyncio.sleep(e.retry_after)


async def overload(args, url: str, grpc_url: str) -> dict:
    from diffnav_client import AsyncDiffnavClient
    from diffnav_client.load import synthetic_scenario

    scene = synthetic_scenario()
    plan = {"num_samples": args.samples, "steps": args.steps, "seed": None}
    target = grpc_url if args.transport == "grpc" else url
    async with (
        AsyncDiffnavClient(target, transport=args.transport, timeout=120) as client,
        AsyncDiffnavClient(grpc_url, transport="grpc", timeout=120) as robots_client,
    ):
        map_id = (await client.put_map(scene["map"])).map_id
        warm = []
        for _ in range(3):  # the server learns its cost model and throughput on these
            t0 = time.perf_counter()
            await client.plan(map_id, scene["scan"], scene["goal"], **plan)
            warm.append(time.perf_counter() - t0)
        out = {"answered": [], "refused": [], "retry_after": [], "errors": Counter()}
        out |= {"replans": [], "replan_errors": Counter(), "session_opens_refused": 0}
        start = time.perf_counter()
        until = start + args.duration
        await asyncio.gather(
            *(
                plan_client(client, map_id, scene, plan, until, args.ignore_retry_after, out)
                for _ in range(args.clients)
            ),
            *(robot(robots_client, map_id, scene, until, args.robot_period, out) for _ in range(args.robots)),
        )
        seconds = time.perf_counter() - start
        after = []
        for _ in range(5):  # right after: one at a time, as usual
            t0 = time.perf_counter()
            answer = await client.plan(map_id, scene["scan"], scene["goal"], **plan)
            after.append((time.perf_counter() - t0, answer.degraded))
    answered = out["answered"]
    return {
        "clients": args.clients,
        "plan": f"{args.samples} x {args.steps}",
        "transport": args.transport,
        "honours_retry_after": not args.ignore_retry_after,
        "seconds": round(seconds, 1),
        "warm_plan_s": percentiles(warm),
        "answered": len(answered),
        "answered_per_s": round(len(answered) / seconds, 2),
        "answer_latency_s": percentiles(answered),
        "answers_over_target": sum(t > TARGET_S for t in answered),
        "refused_with_retry_after": len(out["refused"]),
        "refusal_latency_s": percentiles(out["refused"]),
        "retry_after_s": percentiles(out["retry_after"]),
        "errors_without_retry_after": dict(out["errors"]),
        "robots": args.robots,
        "replan_latency_s": percentiles(out["replans"]),
        "replan_errors": dict(out["replan_errors"]),
        "session_opens_refused": out["session_opens_refused"],
        "after_s": [round(t, 3) for t, _ in after],
        "after_degraded": [d for _, d in after],
    }


def main() -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--url", help="REST base URL of a running server (default: start one)")
    p.add_argument("--grpc-url", help="its gRPC host:port")
    p.add_argument("--models-dir", type=Path, default=ROOT / "models")
    p.add_argument("--transport", choices=("rest", "grpc"), default="rest")
    p.add_argument("--clients", type=int, default=64)
    p.add_argument("--samples", type=int, default=256)
    p.add_argument("--steps", type=int, default=15)
    p.add_argument("--duration", type=float, default=30.0, help="seconds of overload")
    p.add_argument("--robots", type=int, default=4, help="gRPC replan streams during the overload")
    p.add_argument("--robot-period", type=float, default=0.1, help="seconds between a robot's replans")
    p.add_argument("--ignore-retry-after", action="store_true", help="clients retry at once when refused")
    p.add_argument("--server-args", default="", help="extra `diffnav serve` flags for the started server")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()

    if args.url is not None:
        if args.grpc_url is None:
            p.error("--url needs --grpc-url")
        figures = asyncio.run(overload(args, args.url, args.grpc_url))
    else:
        from conftest import ServerProcess

        with tempfile.TemporaryDirectory() as tmp:
            extra = ("--log-level", "warning", *args.server_args.split())
            server = ServerProcess(args.models_dir, Path(tmp) / "data", extra).start()
            try:
                figures = asyncio.run(overload(args, server.url, server.grpc))
            finally:
                server.stop()
    ok = (
        figures["answers_over_target"] == 0
        and not figures["errors_without_retry_after"]
        and not figures["replan_errors"]
        and max(figures["after_s"]) <= TARGET_S
    )
    figures["pass"] = ok
    if args.json:
        print(json.dumps(figures, indent=2))
    else:
        for name, value in figures.items():
            print(f"{name:28} {value}")
    return 0 if ok else 1


if __name__ == "__main__":
    sys.exit(main())
