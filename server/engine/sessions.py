"""Replanning sessions: the state a robot's warm-started replans carry between calls.

A session expires after `idle_s` without a call; at most `max_sessions` are open at once
(OverloadedError beyond, after expired ones are dropped).
"""

import secrets
import threading
import time
from collections import OrderedDict
from dataclasses import dataclass, field

import numpy as np
from diffnav_server.engine.errors import NotFoundError, OverloadedError


@dataclass
class Session:
    model_ref: str  # "name@version" of the joint model that planned it
    map_id: str
    map_ref: object  # what the engine needs to re-resolve the map (id or inline OccupancyMap)
    goal: np.ndarray  # (3,) metric goal
    path: np.ndarray  # (N, 3) last path, normalized frame
    plan_kwargs: dict  # num_samples, steps, seed of the opening plan (used by fallbacks)
    # The replans' noise, one stream per session: a seeded session replays the same replans for
    # the same calls (a fresh generator per replan costs a SeedSequence hash, ~30 us).
    rng: np.random.Generator = field(default_factory=np.random.default_rng)
    seq: int = 0
    id: str = field(default_factory=lambda: secrets.token_hex(12))
    last_used: float = field(default_factory=time.monotonic)
    lock: threading.Lock = field(default_factory=threading.Lock)  # one replan at a time per session


class SessionStore:
    def __init__(self, max_sessions: int = 256, idle_s: float = 300.0, clock=time.monotonic):
        self.max_sessions = max_sessions
        self.idle_s = idle_s
        self.clock = clock
        self.expired = 0  # sessions dropped for idleness so far
        self._sessions: OrderedDict[str, Session] = OrderedDict()  # least recently used first
        self._lock = threading.Lock()

    def _purge_locked(self) -> None:
        """Drop the idle sessions: they are the oldest entries, so a replan pays O(1), not O(n)."""
        cutoff = self.clock() - self.idle_s
        while self._sessions:
            sid, oldest = next(iter(self._sessions.items()))
            if oldest.last_used >= cutoff:
                break
            del self._sessions[sid]
            self.expired += 1

    def _touch_locked(self, session: Session) -> None:
        session.last_used = self.clock()
        self._sessions[session.id] = session
        self._sessions.move_to_end(session.id)

    def add(self, session: Session) -> Session:
        with self._lock:
            self._purge_locked()
            if len(self._sessions) >= self.max_sessions:
                raise OverloadedError(f"too many open sessions (max {self.max_sessions})", retry_after=1.0)
            self._touch_locked(session)
        return session

    def get(self, session_id: str) -> Session:
        """The open session (touching its idle clock), or NotFoundError when unknown or expired."""
        with self._lock:
            self._purge_locked()
            session = self._sessions.get(session_id)
            if session is None:
                raise NotFoundError(f"unknown or expired session {session_id!r}")
            self._touch_locked(session)
            return session

    def close(self, session_id: str) -> None:
        with self._lock:
            if self._sessions.pop(session_id, None) is None:
                raise NotFoundError(f"unknown or expired session {session_id!r}")

    def __len__(self) -> int:
        with self._lock:
            self._purge_locked()
            return len(self._sessions)
