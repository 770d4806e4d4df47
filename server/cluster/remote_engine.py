"""The front's engine when the engine runs as Ray Serve replicas: the `Engine` methods `Service`
calls, each one a deployment-handle call, so REST and gRPC serve the same API unchanged.

Why each piece:
- Every map request carries `multiplexed_model_id=map_id` (a handle per map id, kept), so Serve
  routes it to a replica that already holds the map's encoding (replica.py).
- Sessions live here, as state bytes (diffnav_server.engine.session_state) in the same
  `SessionStore` a single process uses (idle expiry, a bound, 404 when unknown); one replan per
  session at a time. Each replan sends the state to the map's replica and keeps the new state it
  returns, so a replica that dies costs at most the replan in flight, which is retried on another.
- Concurrent replans are batched per map (`MapLanes`): a map has at most `CALLS_PER_MAP` calls
  out, and the replans that queue while they are out go as the next call, all of them in one.
  A lone replan goes at once. Why per map and not a few front-wide groups: a group of every map's
  replans split one call per map meant many calls of 1-3 replans each (tiny warm-start groups on
  the replicas, whose fixed cost per graph call and per Serve call then dominates); a map's lane
  fills while its call is out, so its calls carry its streams together.
- A call that finds its replica dead (`kill -9`, a node lost) is retried: Serve's router stops
  choosing a replica once its controller sees it gone, and replaces it.
"""

import logging
import os
import threading
import time
from collections import Counter, OrderedDict, deque
from dataclasses import dataclass, field

from diffnav_server.cluster.replica import Done, Failed
from diffnav_server.engine.errors import OverloadedError
from diffnav_server.engine.limits import EngineLimits
from diffnav_server.engine.sessions import SessionStore
from ray.exceptions import ActorUnavailableError, RayActorError

from diffnav.maps import OccupancyMap

log = logging.getLogger("diffnav.cluster")

RETRIES = 8  # attempts of a call whose replica died (one every RETRY_S: ~the controller's notice)
RETRY_S = 0.5
CALL_TIMEOUT_S = 120.0  # a call the replicas never answer (the cluster gone) fails instead of hanging
# Replan calls of one map out at once: 1 measured better than 2 (32 streams on 4 maps: 4.0 replans
# a call vs 2.4, less CPU per replan); the next call is sent as soon as one returns.
CALLS_PER_MAP = 1
MAX_GROUP = 64  # replans in one call at most
MAP_HANDLES = 4096  # per-map handles kept (a handle per map id, least recently used dropped)


@dataclass
class RemoteSession:
    """A session as the front keeps it: its state bytes and where it last ran."""

    id: str
    map_id: str
    state: bytes
    replica: str  # the replica that answered its last call
    last_used: float = field(default_factory=time.monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)


def direct(handle):
    """The handle, calling replicas over Serve's own gRPC channel to each replica instead of Ray
    actor tasks (`_by_reference=False`; every replica serves it, TLS as RAY_USE_TLS says): on
    this 2-core VM a call cost ~2.7 ms of the front's CPU and ~2-3 ms of the replica's as an actor
    task, ~1.2 ms each over gRPC. Answers are values (no object refs are passed), and a replica
    lost under a call raises the same ActorUnavailableError, which `Call` retries. A Ray without
    the option, or DIFFNAV_RAY_ACTOR_CALLS=1 (replica ports not reachable from the front), keeps
    actor tasks."""
    if os.environ.get("DIFFNAV_RAY_ACTOR_CALLS") == "1":
        return handle
    try:
        return handle.options(_by_reference=False)
    except TypeError:
        return handle


def map_id_of(map_ref) -> str | None:
    """The multiplexing key of a request's map (a stored id, or an inline map's content id)."""
    if isinstance(map_ref, str):
        return map_ref
    return map_ref.content_id() if isinstance(map_ref, OccupancyMap) else None


class RemoteEngine:
    def __init__(self, handle, directory, limits: EngineLimits, on_close=None):
        self.handle = direct(handle)
        self.directory = directory  # the replicas' directory actor (directory.py)
        self.limits = limits
        self.sessions = SessionStore(limits.max_sessions, limits.session_idle_s)
        self._on_close = on_close
        self._handles: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()
        self._counts = Counter()
        self._replans = MapLanes(self._send_replans, CALLS_PER_MAP, MAX_GROUP, limits.max_queue)
        self.ready = bool(self.models())

    def _handle(self, map_id: str | None):
        if not map_id:
            return self.handle
        with self._lock:
            h = self._handles.get(map_id)
            if h is None:
                h = self._handles[map_id] = self.handle.options(multiplexed_model_id=map_id)
                while len(self._handles) > MAP_HANDLES:
                    self._handles.popitem(last=False)
            else:
                self._handles.move_to_end(map_id)
        return h

    def _submit(self, map_id: str | None, method: str, *args) -> "Call":
        """Send `method` to a replica (the map's, when a map is named); `.result()` waits."""
        return Call(self, getattr(self._handle(map_id), method), method, args)

    def _remote(self, map_id: str | None, method: str, *args) -> Done:
        """Call `method` on a replica and wait; an engine error is raised here as it was there."""
        outcome = self._submit(map_id, method, *args).result()
        if isinstance(outcome, Failed):
            raise outcome.error
        return outcome

    def _call(self, map_id, method: str, *args, **kwargs):
        return self._remote(map_id, "call", method, args, kwargs).value

    def _count(self, key: str) -> None:
        with self._lock:
            self._counts[key] += 1

    # --- the Engine's methods ---------------------------------------------------------

    def models(self):
        return self._call(None, "models")

    def put_map(self, occ):
        return self._call(map_id_of(occ), "put_map", occ)

    def get_map(self, map_id: str):
        return self._call(map_id, "get_map", map_id)

    def delete_map(self, map_id: str) -> None:
        self._call(map_id, "delete_map", map_id)

    def localize(self, map_ref, scan, **kwargs):
        return self._call(map_id_of(map_ref), "localize", map_ref, scan, **kwargs)

    def plan(self, map_ref, scan, goal, *args, **kwargs):
        return self._call(map_id_of(map_ref), "plan", map_ref, scan, goal, *args, **kwargs)

    def open_session(self, map_ref, scan, goal, *args, **kwargs):
        if len(self.sessions) >= self.limits.max_sessions:  # before the replica plans
            raise OverloadedError(f"too many open sessions (max {self.limits.max_sessions})", retry_after=1.0)
        map_id = map_id_of(map_ref)
        done = self._remote(map_id, "open_session", (map_ref, scan, goal, *args), kwargs)
        session_id, result, blob = done.value
        self.sessions.add(RemoteSession(session_id, map_id, blob, done.replica))
        return session_id, result

    def replan(self, session_id: str, scan, odometry=None):
        session = self.sessions.get(session_id)
        with session.lock:
            outcome = self._replans.run(session.map_id, (session.state, scan, odometry))
            if isinstance(outcome, Failed):
                raise outcome.error  # the session's state stays as it was
            result, session.state = outcome.value
            session.replica = outcome.replica
        return result

    def _send_replans(self, map_id: str, steps: list[tuple]) -> "Call":
        """One `replan` call of a map's queued steps (MapLanes sends it, a caller awaits it)."""
        return self._submit(map_id, "replan", steps)

    def close_session(self, session_id: str) -> None:
        self.sessions.close(session_id)

    # --- operations -------------------------------------------------------------------

    def replicas(self) -> list[tuple[dict, dict]]:
        """The live replicas' (entry, engine stats), as they last reported."""
        return _get(self.directory.snapshot.remote())

    def cluster(self) -> list[dict]:
        """`GET /v1/cluster`: each live replica, with the sessions whose last replan it served."""
        by_replica = Counter(s.replica for s in self.sessions.snapshot())
        return [{**entry, "sessions": by_replica[entry["id"]]} for entry, _ in self.replicas()]

    def stats(self) -> dict:
        """The replicas' engine counters summed, the sessions the front's own."""
        total: dict = {}
        replicas = self.replicas()
        for _, stats in replicas:
            _add(total, stats)
        with self._lock:
            counts = dict(self._counts)
        total["sessions"] = {
            "open": len(self.sessions),
            "expired": self.sessions.expired,
            "max": self.limits.max_sessions,
        }
        total["cluster"] = {"replicas": len(replicas), **counts, "replan_calls": self._replans.stats()}
        return total

    def close(self) -> None:
        self._replans.close()
        if self._on_close is not None:
            self._on_close()


@dataclass
class _Waiting:
    """One replan waiting in its map's lane."""

    step: tuple
    done: threading.Event = field(default_factory=threading.Event)
    outcome: object = None
    error: BaseException | None = None
    call: object = None  # set when this caller is handed a call to await for its batch
    batch: list | None = None


@dataclass
class _Lane:
    pending: deque = field(default_factory=deque)
    out: int = 0  # calls of this map in flight


class MapLanes:
    """Per-map batching of replans, with no thread of its own (leader/follower).

    A replan whose map has fewer than `calls_per_map` calls out sends its lane's queue (itself
    and whatever queued) as one call and awaits it; one that finds them all out waits in the
    lane. When a call returns, its awaiting thread hands every caller its outcome and, if the
    lane has queued replans, sends them at once as the next call and hands that call to one of
    them to await (so the replica gets the next batch without waiting on a thread wake-up, and
    the thread whose own answer is in returns to its client). At most `max_queue` replans wait
    across all maps (OverloadedError beyond, as the engine's queue)."""

    def __init__(self, send, calls_per_map: int, max_group: int, max_queue: int):
        self.send = send  # (map id, steps) -> Call
        self.calls_per_map, self.max_group, self.max_queue = calls_per_map, max_group, max_queue
        self.calls = self.requests = self.rejected = 0
        self._lanes: dict[str, _Lane] = {}
        self._queued = 0
        self._closed = False
        self._lock = threading.Lock()

    def run(self, map_id: str, step: tuple):
        """This replan's outcome (Done or Failed), sent in a call with its map's queued replans."""
        me = _Waiting(step)
        with self._lock:
            if self._closed:
                raise OverloadedError("the engine is shutting down", retry_after=1.0, http_status=503)
            lane = self._lanes.get(map_id)
            if lane is None:
                lane = self._lanes[map_id] = _Lane()
            if lane.out < self.calls_per_map:
                lane.out += 1
                batch = self._take_locked(lane, first=me)
            elif self._queued >= self.max_queue:
                self.rejected += 1
                raise OverloadedError("replan queue is full", retry_after=1.0)
            else:
                lane.pending.append(me)
                self._queued += 1
                batch = None
        if batch is not None:
            me.batch, me.call = batch, self._send(map_id, batch)
        while True:
            if me.call is not None:  # this thread awaits a call (its own, or one handed to it)
                batch, call = me.batch, me.call
                me.batch = me.call = None
                self._await(map_id, lane, batch, call)
            if me.done.is_set() and me.call is None:
                break
            me.done.wait()
        if me.error is not None:
            raise me.error
        return me.outcome

    def _take_locked(self, lane: _Lane, first: _Waiting | None = None) -> list[_Waiting]:
        batch = [first] if first is not None else []
        while lane.pending and len(batch) < self.max_group:
            batch.append(lane.pending.popleft())
            self._queued -= 1
        self.calls += 1
        self.requests += len(batch)
        return batch

    def _send(self, map_id: str, batch: list[_Waiting]):
        try:
            return self.send(map_id, [w.step for w in batch])
        except Exception as e:  # the handle refused it: every caller of the batch gets the error
            return _Raised(e)

    def _await(self, map_id: str, lane: _Lane, batch: list[_Waiting], call) -> None:
        """Wait for `call`, send the lane's next batch, then hand every caller its outcome."""
        try:
            outcomes, error = call.result(), None
            if len(outcomes) != len(batch):
                raise RuntimeError(f"{len(outcomes)} answers to {len(batch)} replans")
        except Exception as e:
            outcomes, error = [None] * len(batch), e
        nxt = None
        with self._lock:
            if lane.pending:
                nxt = self._take_locked(lane)
            else:
                lane.out -= 1
                if lane.out == 0 and self._lanes.get(map_id) is lane:
                    del self._lanes[map_id]  # an idle map keeps no lane
        if nxt is not None:  # sent before this batch's callers wake: the replica is not kept idle
            nxt[0].batch, nxt[0].call = nxt, self._send(map_id, nxt)
            nxt[0].done.set()  # not done: woken to await the call
        for w, outcome in zip(batch, outcomes, strict=True):
            w.outcome, w.error = outcome, error
            if w.call is None:
                w.done.set()

    def stats(self) -> dict:
        with self._lock:
            return {
                "calls": self.calls,
                "requests": self.requests,
                "rejections": self.rejected,
                "queued": self._queued,
            }

    def close(self) -> None:
        with self._lock:
            self._closed = True


class _Raised:
    """A call that could not be sent: its `result()` raises the error."""

    def __init__(self, error: BaseException):
        self.error = error

    def result(self):
        raise self.error


class Call:
    """One handle call in flight; `result()` resends it while its replica turns out dead (Serve's
    router stops choosing a replica once its controller sees it gone, and replaces it)."""

    def __init__(self, engine: RemoteEngine, method, name: str, args: tuple):
        self.engine, self.method, self.name, self.args = engine, method, name, args
        self.response = method.remote(*args)

    def result(self):
        for attempt in range(RETRIES):
            try:
                return self.response.result(timeout_s=CALL_TIMEOUT_S)
            except (RayActorError, ActorUnavailableError) as e:  # the replica died under the call
                self.engine._count("retries")
                log.warning("replica lost, retrying", extra={"method": self.name, "error": str(e)[:200]})
                if attempt == RETRIES - 1:
                    raise OverloadedError(
                        "no engine replica answered", retry_after=1.0, http_status=503
                    ) from e
                time.sleep(RETRY_S)
                self.response = self.method.remote(*self.args)


def _get(ref):
    import ray

    return ray.get(ref, timeout=10.0)


def _add(total: dict, stats: dict) -> None:
    """total += stats, leaf by leaf (numbers summed, nested dicts recursed)."""
    for key, value in stats.items():
        if isinstance(value, dict):
            _add(total.setdefault(key, {}), value)
        elif isinstance(value, int | float) and not isinstance(value, bool):
            total[key] = total.get(key, 0) + value
