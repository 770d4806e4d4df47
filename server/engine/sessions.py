"""Open replanning sessions (diffnav_server.engine.replanning.Session), by id.

A session expires after `idle_s` without a call; at most `max_sessions` are open at once
(OverloadedError beyond, after expired ones are dropped).
"""

import threading
import time
from collections import OrderedDict

from diffnav_server.engine.errors import NotFoundError, OverloadedError


class SessionStore:
    def __init__(self, max_sessions: int = 256, idle_s: float = 300.0, clock=time.monotonic):
        self.max_sessions = max_sessions
        self.idle_s = idle_s
        self.clock = clock
        self.expired = 0  # sessions dropped for idleness so far
        self._sessions: OrderedDict = OrderedDict()  # id -> Session  # least recently used first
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

    def _touch_locked(self, session) -> None:
        session.last_used = self.clock()
        self._sessions[session.id] = session
        self._sessions.move_to_end(session.id)

    def add(self, session):
        with self._lock:
            self._purge_locked()
            if len(self._sessions) >= self.max_sessions:
                raise OverloadedError(f"too many open sessions (max {self.max_sessions})", retry_after=1.0)
            self._touch_locked(session)
        return session

    def get(self, session_id: str):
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

    def snapshot(self) -> list:
        """The open sessions (expired ones dropped first), least recently used first."""
        with self._lock:
            self._purge_locked()
            return list(self._sessions.values())

    def __len__(self) -> int:
        with self._lock:
            self._purge_locked()
            return len(self._sessions)
