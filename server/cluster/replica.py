"""One engine replica: a Ray Serve deployment around `diffnav_server.engine.Engine`.

Why each piece:
- Map affinity is Ray Serve model multiplexing keyed by map id: the front sets
  `multiplexed_model_id=map_id` on every map request, and `map_slot` registers the id with this
  replica, so Serve routes that map's later requests here, where its encoding is cached.
- Sessions are stateless here: `open_session` and `replan` take and return the session's state
  (diffnav_server.engine.session_state), so the front can send any session to any replica.
  `replan` takes a list: the front sends the replans that queued up while its last call was out
  as one call, so Serve's per-call cost (a few ms of CPU on this 2-core VM) is paid per group.
- Engine work runs in a thread pool: concurrent replans must reach the engine together, where
  they are grouped into one graph call (diffnav_server.engine.groups). The engine's replan
  groups are `CallGroups` here: the steps of one call form one group. The engine's own runner
  lets the first callers run alone (no wait when idle), which split a call of 8 steps into
  groups of 1, 1 and 6: three graph calls, whose fixed cost is most of a small group's.
- Engine errors come back as values (`Failed`), not raised through Ray: the front re-raises the
  same `EngineError`, so a 404 or 422 means the same through the replicas as in one process.
- A reporter thread tells the directory actor (directory.py) this replica's pid, node, maps
  cached and counters every `REPORT_S`, which is what `GET /v1/cluster` lists.
"""

import asyncio
import functools
import json
import logging
import threading
import time
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path

import ray
from diffnav_server.cluster.directory import directory
from diffnav_server.engine import Engine
from diffnav_server.engine import session_state as state
from diffnav_server.engine.errors import EngineError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.inputs import finite
from diffnav_server.engine.types import Odometry
from diffnav_server.service import local_replica
from ray import serve

log = logging.getLogger("diffnav.cluster")

DEFAULT_DIRECTORY = "diffnav-replicas"  # the directory actor of the application "diffnav"
REPORT_S = 0.5  # seconds between a replica's reports to the directory
# Serve runs a replica's methods on its own event loop thread (no hop to a second loop: they only
# hand the work to the pool), and keeps per-request logs off stderr (the front logs requests).
REPLICA_ENV = {"RAY_SERVE_RUN_USER_CODE_IN_SEPARATE_THREAD": "0", "RAY_SERVE_LOG_TO_STDERR": "0"}
MAPS_PER_REPLICA = 64  # map ids a replica stays on the router's list for (memory: the engine's byte LRU)
HOLD_S = 0.1  # longest a ready replan group waits for the rest of its call's steps


class CallGroups(GroupRunner):
    """The engine's replan groups in a replica: the steps of one `replan` call form one group.

    `expect(n)` announces a call's n steps; each step arrives when its thread reaches the group
    runner (or `arrived()` when it never does: an error before its warm start). While steps are
    announced and not all in, no step runs alone and a free worker waits (at most HOLD_S) for
    them, so the call's warm starts are one graph call. With none announced (a replan reached
    otherwise) it is the engine's GroupRunner."""

    def __init__(self, base: GroupRunner, threads: int):
        self._expected = 0  # announced steps not in yet (set before the workers start)
        self._local = threading.local()
        self.threads = threads  # the pool's: that many steps queued and none more can arrive
        super().__init__(base.process, base.max_group, base.max_queue, base.workers, base.name)

    def expect(self, n: int) -> None:
        with self._cond:
            self._expected += n

    def step(self) -> None:
        """On a pool thread, before a step of an announced call."""
        self._local.announced = True

    def arrived(self) -> None:
        """On a pool thread, after the step: counts it in if its replan never reached `run`."""
        if getattr(self._local, "announced", False):
            self._local.announced = False
            with self._cond:
                self._expected -= 1
                self._cond.notify_all()

    def _arriving(self) -> None:
        if getattr(self._local, "announced", False):  # counted in with its item queued
            self._local.announced = False
            self._expected -= 1

    def _inline_ok(self) -> bool:
        return self._expected <= 0 and super()._inline_ok()

    def _take(self):
        with self._cond:
            deadline = None
            while True:
                if self._closed and not self._pending:
                    return None
                if self._running < self.workers and self._pending:
                    full = len(self._pending) >= min(self.max_group, self.threads)
                    if self._expected <= 0 or full or self._closed:
                        break
                    now = time.monotonic()
                    deadline = deadline or now + HOLD_S
                    if now >= deadline:
                        break
                    self._cond.wait(deadline - now)
                else:
                    self._cond.wait()
            group = self._select()
            self._running += 1
            return group


@dataclass(frozen=True)
class ReplicaConfig:
    """What every replica loads: the same models and the same (shared) data directory."""

    models_dir: Path | None
    data_dir: Path
    engine_limits: dict  # EngineLimits fields (max_samples, max_steps, threads, ...)
    directory: str  # the directory actor's name (namespace DIRECTORY_NAMESPACE)
    pool_threads: int = 64  # engine calls in flight in this replica at once


@dataclass
class Failed:
    """An engine error, carried back to the front as a value."""

    error: EngineError


@dataclass
class Done:
    """An engine answer and the replica that gave it."""

    value: object
    replica: str


class EngineReplica:
    """The deployment's class; `deployment()` wraps it with its Serve options."""

    def __init__(self, config: ReplicaConfig):
        self.engine = Engine.from_dirs(config.models_dir, config.data_dir, **config.engine_limits)
        self.groups = None
        if self.engine.replans is not None:  # batching on: a call's steps are one group
            base, self.groups = self.engine.replans, CallGroups(self.engine.replans, config.pool_threads)
            self.engine.replans = self.groups
            base.close()
        self.pool = ThreadPoolExecutor(config.pool_threads, thread_name_prefix="engine")
        self.id = serve.get_replica_context().replica_id.unique_id
        self.node_id = ray.get_runtime_context().get_node_id()
        self.directory = directory(config.directory)
        self._stop = threading.Event()
        threading.Thread(target=self._report, name="report", daemon=True).start()

    def _report(self) -> None:
        while not self._stop.wait(REPORT_S):
            try:
                entry = {**local_replica(self.engine, self.id), "ray_node_id": self.node_id}
                self.directory.report.remote(entry, self.engine.stats())
            except Exception:  # the directory restarting or Ray shutting down: report again later
                log.debug("report failed", exc_info=True)

    @serve.multiplexed(max_num_models_per_replica=MAPS_PER_REPLICA)
    async def map_slot(self, map_id: str) -> str:
        """Registers `map_id` with this replica for Serve's router; the encoding itself is the
        engine's (cached on first use, evicted by its byte budget)."""
        return map_id

    async def _slot(self) -> None:
        map_id = serve.get_multiplexed_model_id()
        if map_id:
            await self.map_slot(map_id)

    async def _run(self, fn, *args, **kwargs):
        await self._slot()
        call = functools.partial(fn, *args, **kwargs)
        try:
            value = await asyncio.get_running_loop().run_in_executor(self.pool, call)
        except EngineError as e:
            return Failed(e)
        return Done(value, self.id)

    async def call(self, method: str, args: tuple, kwargs: dict):
        """A stateless engine method (maps, models, localize, plan)."""
        return await self._run(getattr(self.engine, method), *args, **kwargs)

    async def open_session(self, args: tuple, kwargs: dict):
        """Open a session and hand its state back: -> (session id, plan result, state bytes)."""
        return await self._run(self._open, args, kwargs)

    async def replan(self, steps: list[tuple]):
        """Replans of several sessions, (state bytes, scan, odometry) each, sent as one call by the
        front (one Serve round trip for the lot): run at once, so the engine groups their warm
        starts (one group: CallGroups). -> per step, Done((replan result, new state bytes)) or Failed."""
        await self._slot()  # once per call, not per step
        if self.groups is not None:
            self.groups.expect(len(steps))
        futures = [self.pool.submit(self._step, *step) for step in steps]
        await _all_done(futures)  # one wake-up of this loop per call, not one per step
        out = []
        for f in futures:
            error = f.exception()
            if error is not None and not isinstance(error, EngineError):
                raise error
            out.append(Failed(error) if error is not None else Done(f.result(), self.id))
        return out

    def _step(self, blob: bytes, scan, odometry):
        if self.groups is None:
            return self._replan(blob, scan, odometry)
        self.groups.step()
        try:
            return self._replan(blob, scan, odometry)
        finally:
            self.groups.arrived()

    def _open(self, args, kwargs):
        session_id, result = self.engine.open_session(*args, **kwargs)
        session = self.engine.sessions.get(session_id)
        self.engine.sessions.close(session_id)  # the front keeps it
        return session_id, result, state.dumps(session)

    def _replan(self, blob: bytes, scan, odometry):
        session = state.loads(blob)
        odo = None
        if odometry is not None:
            odo = finite("odometry", odometry.to_array() if isinstance(odometry, Odometry) else odometry)
        with session.lock:
            result = self.engine.replanner.replan(session, scan, odo)
        return result, state.dumps(session)

    def check_health(self) -> None:
        """Serve's health check: a replica without a model is restarted."""
        if not self.engine.ready:
            raise RuntimeError("no model loaded")

    def __del__(self):
        self._stop.set()
        self.engine.close()


async def _all_done(futures: list) -> None:
    """Wait on the event loop for concurrent futures, woken once when the last one is done."""
    loop = asyncio.get_running_loop()
    waiter = loop.create_future()
    left, lock = [len(futures)], threading.Lock()

    def wake(_) -> None:
        with lock:
            left[0] -= 1
            last = left[0] == 0
        if last:
            loop.call_soon_threadsafe(lambda: waiter.done() or waiter.set_result(None))

    if not futures:
        return
    for f in futures:
        f.add_done_callback(wake)
    await waiter


def deployment(num_replicas: int, cpus: float, max_ongoing: int = 64):
    """The Serve deployment of `EngineReplica` with these options."""
    return serve.deployment(
        EngineReplica,
        name="engine",
        num_replicas=num_replicas,
        ray_actor_options={"num_cpus": cpus, "runtime_env": {"env_vars": REPLICA_ENV}},
        max_ongoing_requests=max_ongoing,
        # The front logs requests; a replica's access log line per call is CPU the engine needs.
        logging_config={"enable_access_log": False},
        health_check_period_s=2.0,
        health_check_timeout_s=10.0,
        graceful_shutdown_timeout_s=5.0,
    )


def app(args: dict):
    """Serve's application builder, for deploying the replicas without a front of ours:
    `serve run diffnav_server.cluster.replica:app data_dir=/shared/diffnav replicas=4`, or a KubeRay
    RayService's serveConfigV2 (import_path). A front then joins with
    `diffnav serve --replicas N --ray-address auto --attach`. Args (strings): data_dir, models_dir,
    replicas, replica_cpus, engine_limits (JSON of EngineLimits fields)."""
    cpus = float(args.get("replica_cpus", 1.0))
    limits = {"threads": max(1, int(cpus)), **json.loads(args.get("engine_limits", "{}"))}
    models_dir = Path(args["models_dir"]) if args.get("models_dir") else None
    config = ReplicaConfig(models_dir, Path(args["data_dir"]), limits, DEFAULT_DIRECTORY)
    return deployment(int(args.get("replicas", 1)), cpus).bind(config)
