"""The front's engine when the engine runs as Ray Serve replicas: the `Engine` methods `Service`
calls, each one a deployment-handle call, so REST and gRPC serve the same API unchanged.

Why each piece:
- Every map request carries `multiplexed_model_id=map_id` (a handle per map id, kept), so Serve
  routes it to a replica that already holds the map's encoding (replica.py).
- Sessions live here, as state bytes (diffnav_server.engine.session_state) in the same
  `SessionStore` a single process uses (idle expiry, a bound, 404 when unknown); one replan per
  session at a time. Each replan sends the state to the map's replica and keeps the new state it
  returns, so a replica that dies costs at most the replan in flight, which is retried on another.
- Concurrent replans are grouped (diffnav_server.engine.groups.GroupRunner, as the engine groups
  warm starts): those queued while earlier groups are out go as one call per map, not one each.
- A call that finds its replica dead (`kill -9`, a node lost) is retried: Serve's router stops
  choosing a replica once its controller sees it gone, and replaces it.
"""

import logging
import threading
import time
from collections import Counter, OrderedDict
from dataclasses import dataclass, field

from diffnav_server.cluster.replica import Done, Failed
from diffnav_server.engine.errors import OverloadedError
from diffnav_server.engine.groups import GroupRunner
from diffnav_server.engine.limits import EngineLimits
from diffnav_server.engine.sessions import SessionStore
from ray.exceptions import ActorUnavailableError, RayActorError

from diffnav.maps import OccupancyMap

log = logging.getLogger("diffnav.cluster")

RETRIES = 8  # attempts of a call whose replica died (one every RETRY_S: ~the controller's notice)
RETRY_S = 0.5
CALL_TIMEOUT_S = 120.0  # a call the replicas never answer (the cluster gone) fails instead of hanging
GROUPS_OUT = 4  # replan groups in flight at once (each is one call per map)
MAX_GROUP = 64  # replans in one group at most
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


def map_id_of(map_ref) -> str | None:
    """The multiplexing key of a request's map (a stored id, or an inline map's content id)."""
    if isinstance(map_ref, str):
        return map_ref
    return map_ref.content_id() if isinstance(map_ref, OccupancyMap) else None


class RemoteEngine:
    def __init__(self, handle, directory, limits: EngineLimits, on_close=None):
        self.handle = handle
        self.directory = directory  # the replicas' directory actor (directory.py)
        self.limits = limits
        self.sessions = SessionStore(limits.max_sessions, limits.session_idle_s)
        self._on_close = on_close
        self._handles: OrderedDict[str, object] = OrderedDict()
        self._lock = threading.Lock()
        self._counts = Counter()
        self._replans = GroupRunner(self._replan_group, MAX_GROUP, limits.max_queue, GROUPS_OUT, "replan")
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
            outcome = self._replans.run((session.map_id, (session.state, scan, odometry)))
            if isinstance(outcome, Failed):
                raise outcome.error  # the session's state stays as it was
            result, session.state = outcome.value
            session.replica = outcome.replica
        return result

    def _replan_group(self, requests: list[tuple]) -> list:
        """A group of (map id, step): one `replan` call per map, all sent before any is awaited.
        -> per request, Done or Failed (GroupRunner hands each caller its own)."""
        by_map: dict[str, list[int]] = {}
        for i, (map_id, _) in enumerate(requests):
            by_map.setdefault(map_id, []).append(i)
        calls = [
            (rows, self._submit(map_id, "replan", [requests[i][1] for i in rows]))
            for map_id, rows in by_map.items()
        ]
        out: list = [None] * len(requests)
        for rows, call in calls:
            for i, outcome in zip(rows, call.result(), strict=True):
                out[i] = outcome
        return out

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
        total["cluster"] = {"replicas": len(replicas), **counts}
        return total

    def close(self) -> None:
        self._replans.close()
        if self._on_close is not None:
            self._on_close()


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
