"""`diffnav-load`: measure a running server's throughput and latency.

Closed loop (`--concurrency 1,4,16,32`: that many workers, each sending its next request when
the last one is answered) or open loop (`--rate R` requests per second, latency counted from
each request's scheduled time so a slow server cannot hide its queueing). It runs localize,
plan or streaming replan sessions over REST or gRPC, for `--duration` seconds or `--requests`
requests per level, and prints p50/p90/p95/p99/max from an HDR histogram plus errors by code.
"""

import argparse
import asyncio
import ipaddress
import json
import math
import sys
import time
from collections import Counter
from dataclasses import asdict, dataclass, field
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from hdrh.histogram import HdrHistogram

from diffnav_client.client import AsyncDiffnavClient
from diffnav_client.errors import DiffnavError
from diffnav_client.maps import cast_scan, occupancy_grid
from diffnav_client.types import Odometry, Pose


def synthetic_scenario(size: int = 64, resolution: float = 0.05, num_rays: int = 64) -> dict:
    """An open square with five round obstacles (like the models' training worlds), a robot pose,
    its scan (ray marched) and a goal."""
    rows, cols = np.mgrid[0:size, 0:size] + 0.5  # (H, W) cell centers, row 0 at the bottom
    discs = [(0.3, 0.55, 0.1), (0.55, 0.3, 0.08), (0.7, 0.6, 0.12), (0.35, 0.85, 0.07), (0.85, 0.2, 0.06)]
    occupied = np.zeros((size, size), dtype=bool)  # (H, W)
    for cx, cy, r in discs:  # in units of the map side
        occupied |= (cols / size - cx) ** 2 + (rows / size - cy) ** 2 <= r**2
    start = np.array([0.45 * size * resolution, 0.45 * size * resolution, 0.3])
    ranges = cast_scan(occupied, resolution, start, num_rays)
    goal = Pose(0.8 * size * resolution, 0.75 * size * resolution, 0.0)
    return {"map": occupancy_grid(occupied, resolution), "scan": {"ranges": ranges}, "goal": goal.to_dict()}


@dataclass
class LevelResult:
    """One load level: what was sent, how much came back, and how fast."""

    op: str
    transport: str
    concurrency: int | None
    rate: float | None
    requests: int = 0
    errors: dict[str, int] = field(default_factory=dict)
    seconds: float = 0.0
    throughput: float = 0.0  # answered requests per second
    latency_ms: dict[str, float] = field(default_factory=dict)  # p50, p90, p95, p99, max, mean
    warm_start_fraction: float | None = None  # replan only: share of answers not from a full-plan fallback
    arrivals: int | None = None  # replan only: answers that said `arrived`
    relocalizations: int | None = None  # replan only: answers that said `relocalized`
    confidence_mean: float | None = None  # mean `confidence` of the answers
    modes_mean: float | None = None  # mean number of `modes` per answer


class Recorder:
    def __init__(self):
        self.histogram = HdrHistogram(1, 120_000_000, 3)  # microseconds, 1 us .. 120 s
        self.errors: Counter = Counter()
        self.ok = 0
        self.warm_starts = 0  # replans the server answered warm-started (not by a full-plan fallback)
        self.arrivals = 0  # replans that said arrived
        self.relocalizations = 0  # replans that said relocalized
        self.confidence = 0.0  # sum over answers
        self.modes = 0  # sum over answers

    def answer(self, result) -> None:
        """What an answer says besides its latency: warm start, arrival, relocalization, modes."""
        self.warm_starts += bool(getattr(result, "warm_start", False))
        self.arrivals += bool(getattr(result, "arrived", False))
        self.relocalizations += bool(getattr(result, "relocalized", False))
        self.confidence += float(getattr(result, "confidence", 0.0))
        self.modes += len(getattr(result, "modes", ()))

    def record(self, seconds: float) -> None:
        self.histogram.record_value(max(1, round(seconds * 1e6)))
        self.ok += 1

    def result(self, level: LevelResult, seconds: float) -> LevelResult:
        h = self.histogram
        level.requests = self.ok + sum(self.errors.values())
        level.errors = dict(self.errors)
        level.seconds = round(seconds, 3)
        level.throughput = round(self.ok / seconds, 2) if seconds > 0 else 0.0
        if level.op == "replan" and self.ok:
            level.warm_start_fraction = round(self.warm_starts / self.ok, 3)
            level.arrivals, level.relocalizations = self.arrivals, self.relocalizations
        if self.ok:
            level.confidence_mean = round(self.confidence / self.ok, 4)
            level.modes_mean = round(self.modes / self.ok, 3)
        if self.ok:
            level.latency_ms = {f"p{q:g}": h.get_value_at_percentile(q) / 1e3 for q in (50, 90, 95, 99)}
            level.latency_ms.update(max=h.get_max_value() / 1e3, mean=round(h.get_mean_value() / 1e3, 3))
        return level


class Workload:
    """One request of the chosen operation; replan workers each hold their own session."""

    def __init__(self, client: AsyncDiffnavClient, op: str, scenario: dict, map_id: str, args):
        self.client, self.op, self.scenario, self.map_id, self.args = client, op, scenario, map_id, args
        self.options = {"num_samples": args.num_samples, "seed": args.seed, "selection": args.selection}
        if args.steps is not None:
            self.options["steps"] = args.steps
        if args.deadline_ms is not None:
            self.options["deadline_ms"] = args.deadline_ms

    async def open(self, attempts: int = 20):
        """A replan worker's session; an overloaded server's refusal is retried after its Retry-After
        (a fleet that starts at once is admitted a few sessions at a time)."""
        if self.op != "replan":
            return None
        for attempt in range(attempts):
            try:
                return await self.client.replan_session(
                    self.map_id, self.scenario["goal"], self.scenario["scan"], **self.options
                ).open()
            except DiffnavError as e:
                if e.retry_after is None or attempt == attempts - 1:
                    raise
                await asyncio.sleep(e.retry_after)

    async def once(self, session):
        if self.op == "localize":
            return await self.client.localize(self.map_id, self.scenario["scan"], **self.options)
        if self.op == "plan":
            return await self.client.plan(
                self.map_id, self.scenario["scan"], self.scenario["goal"], **self.options
            )
        # The scenario's scan never changes: the robot reports that it holds still.
        return await session.replan(self.scenario["scan"], Odometry(0.0, 0.0, 0.0))


async def _timed(work: Workload, session, recorder: Recorder, since: float) -> None:
    try:
        result = await work.once(session)
        recorder.record(time.perf_counter() - since)
        recorder.answer(result)
    except DiffnavError as e:
        recorder.errors[f"{e.status} {e.code}"] += 1
    except Exception as e:  # a transport failure is an error of this run, not a crash of the tester
        recorder.errors[type(e).__name__] += 1


async def closed_loop(
    work: Workload, concurrency: int, duration: float, requests: int | None, recorder: Recorder
) -> float:
    sessions = await asyncio.gather(
        *(work.open() for _ in range(concurrency))
    )  # opened before the clock runs
    budget = [requests if requests is not None else math.inf]
    start = time.perf_counter()
    deadline = start + duration

    async def worker(session):
        while time.perf_counter() < deadline and budget[0] > 0:
            budget[0] -= 1
            await _timed(work, session, recorder, time.perf_counter())

    await asyncio.gather(*(worker(s) for s in sessions))
    seconds = time.perf_counter() - start
    await asyncio.gather(*(s.close() for s in sessions if s is not None))
    return seconds


async def open_loop(
    work: Workload, rate: float, duration: float, requests: int | None, recorder: Recorder, max_in_flight: int
) -> float:
    count = int(duration * rate) if requests is None else requests
    sessions = asyncio.Queue()
    for _ in range(max_in_flight if work.op == "replan" else 0):
        sessions.put_nowait(await work.open())
    gate = asyncio.Semaphore(max_in_flight)

    async def one(scheduled: float):
        async with gate:
            session = await sessions.get() if work.op == "replan" else None
            try:
                await _timed(work, session, recorder, scheduled)
            finally:
                if session is not None:
                    sessions.put_nowait(session)

    start = time.perf_counter()
    tasks = []
    for k in range(count):
        scheduled = start + k / rate
        await asyncio.sleep(max(0.0, scheduled - time.perf_counter()))
        tasks.append(asyncio.create_task(one(scheduled)))
    await asyncio.gather(*tasks)
    seconds = time.perf_counter() - start
    while not sessions.empty():
        await sessions.get_nowait().close()
    return seconds


async def run_level(args, scenario: dict, concurrency: int | None, rate: float | None) -> LevelResult:
    url = args.grpc_url if args.transport == "grpc" else args.url
    token = None if args.token_file is None else args.token_file.read_text().strip()
    async with AsyncDiffnavClient(
        url, transport=args.transport, timeout=args.timeout, token=token, ca_file=args.ca_file
    ) as client:
        map_id = (await client.put_map(scenario["map"])).map_id
        work = Workload(client, args.op, scenario, map_id, args)
        for _ in range(args.warmup):
            session = await work.open()
            await work.once(session)
            if session is not None:
                await session.close()
        recorder = Recorder()
        if rate is None:
            seconds = await closed_loop(work, concurrency, args.duration, args.requests, recorder)
        else:
            seconds = await open_loop(work, rate, args.duration, args.requests, recorder, args.max_in_flight)
    return recorder.result(LevelResult(args.op, args.transport, concurrency, rate), seconds)


def is_loopback(url: str) -> bool:
    host = urlsplit(url if "//" in url else f"//{url}").hostname or ""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def print_table(results: list[LevelResult]) -> None:
    print(
        f"{'op':9} {'transport':9} {'load':>10} {'requests':>9} {'errors':>7} {'req/s':>9} "
        f"{'p50':>8} {'p90':>8} {'p95':>8} {'p99':>8} {'max':>8}  (ms)"
    )
    for r in results:
        load = f"c={r.concurrency}" if r.rate is None else f"{r.rate:g}/s"
        lat = [f"{r.latency_ms.get(k, float('nan')):8.2f}" for k in ("p50", "p90", "p95", "p99", "max")]
        print(
            f"{r.op:9} {r.transport:9} {load:>10} {r.requests:9d} {sum(r.errors.values()):7d} "
            f"{r.throughput:9.1f} {' '.join(lat)}"
        )
        if r.warm_start_fraction is not None:
            print(
                f"    warm-started replans: {100 * r.warm_start_fraction:.1f}%, arrived: {r.arrivals}, "
                f"relocalized: {r.relocalizations}"
            )
        if r.confidence_mean is not None:
            print(f"    mean confidence: {r.confidence_mean:.3f}, mean modes per answer: {r.modes_mean:.2f}")
        for code, n in sorted(r.errors.items()):
            print(f"    error {code}: {n}")


def parse_args(argv=None):
    p = argparse.ArgumentParser(prog="diffnav-load", description=__doc__.split("\n\n")[0])
    p.add_argument("--url", default="http://127.0.0.1:8000", help="REST base URL")
    p.add_argument("--grpc-url", default="127.0.0.1:50051", help="gRPC host:port")
    p.add_argument("--transport", choices=("rest", "grpc"), default="rest")
    p.add_argument("--op", choices=("localize", "plan", "replan"), default="plan")
    p.add_argument("--concurrency", default="1,4,16,32", help="comma-separated closed-loop levels")
    p.add_argument("--rate", type=float, help="open loop at this many requests/s (instead of --concurrency)")
    p.add_argument("--max-in-flight", type=int, default=64, help="open loop: requests (sessions) at once")
    p.add_argument("--duration", type=float, default=10.0, help="seconds per level")
    p.add_argument("--requests", type=int, help="stop each level after this many requests")
    p.add_argument("--num-samples", type=int, default=64)
    p.add_argument("--steps", type=int, help="denoising steps (default: the server's)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument(
        "--selection",
        choices=("posterior", "kde", "scan"),
        default=None,
        help="selection rule (default: the server's)",
    )
    p.add_argument("--warmup", type=int, default=2, help="unmeasured requests before each level")
    p.add_argument("--timeout", type=float, default=30.0, help="per-request timeout, seconds")
    p.add_argument("--deadline-ms", type=float, help="each request's deadline_ms (the server may degrade)")
    p.add_argument("--token-file", type=Path, help="file holding the server's Bearer token")
    p.add_argument("--ca-file", type=Path, help="PEM CA to trust for TLS (https:// URL; gRPC: turns TLS on)")
    p.add_argument("--scenario", type=Path, help="JSON with 'map', 'scan' and 'goal' in the wire form")
    p.add_argument("--allow-remote", action="store_true", help="allow a server that is not on loopback")
    p.add_argument("--json", action="store_true", help="print the results as JSON")
    args = p.parse_args(argv)
    if args.duration <= 0 or (args.requests is not None and args.requests <= 0):
        p.error("--duration and --requests must be positive")
    if args.rate is not None and args.rate <= 0:
        p.error("--rate must be positive")
    url = args.grpc_url if args.transport == "grpc" else args.url
    if not args.allow_remote and not is_loopback(url):
        p.error(f"{url} is not a loopback address (pass --allow-remote to load-test another host)")
    try:
        args.levels = [int(c) for c in args.concurrency.split(",")]
    except ValueError:
        p.error(f"--concurrency must be integers like 1,4,16,32, not {args.concurrency!r}")
    if any(c < 1 for c in args.levels):
        p.error("--concurrency levels must be >= 1")
    return args


def main(argv=None) -> int:
    args = parse_args(argv)
    scenario = json.loads(args.scenario.read_text()) if args.scenario else synthetic_scenario()
    loads = [(None, args.rate)] if args.rate is not None else [(c, None) for c in args.levels]
    results = []
    try:
        for concurrency, rate in loads:
            results.append(asyncio.run(run_level(args, scenario, concurrency, rate)))
    except DiffnavError as e:
        print(f"diffnav-load: setup failed: {e}", file=sys.stderr)
        return 2
    if args.json:
        print(json.dumps([asdict(r) for r in results], indent=2))
    else:
        print_table(results)
    return 1 if any(r.errors for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
