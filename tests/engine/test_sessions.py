"""The session store: idle sessions expire by their own last use, not by when they opened."""

import numpy as np
import pytest
from diffnav_server.engine.errors import NotFoundError, OverloadedError
from diffnav_server.engine.replanning import Session
from diffnav_server.engine.sessions import SessionStore
from diffnav_server.engine.types import GoalTolerance

from diffnav.diffusion.posterior import Modes


class Clock:
    def __init__(self):
        self.now = 0.0

    def __call__(self) -> float:
        return self.now


def _session() -> Session:
    modes = Modes(np.zeros((1, 3)), np.ones(1), np.zeros((1, 3)), np.zeros(4, dtype=np.int64))
    path, pose = np.zeros((4, 3)), np.zeros(3)
    return Session("joint@1", "m", "m", pose, GoalTolerance(0.1), 0.0, path, pose, modes, 64, {})


def test_sessions_expire_by_last_use_in_any_order():
    clock = Clock()
    store = SessionStore(max_sessions=8, idle_s=10.0, clock=clock)
    a, b, c = (store.add(_session()) for _ in range(3))  # opened at t = 0
    clock.now = 6.0
    store.get(a.id)  # a is used again: it outlives b and c, opened after it
    clock.now = 9.0
    store.get(c.id)
    clock.now = 12.0  # b idle 12 s: gone; a idle 6 s, c 3 s: kept
    with pytest.raises(NotFoundError):
        store.get(b.id)
    assert store.expired == 1 and len(store) == 2
    clock.now = 16.5  # a idle 10.5 s: gone; c idle 7.5 s
    assert len(store) == 1 and store.get(c.id) is c and store.expired == 2
    clock.now = 100.0
    assert len(store) == 0 and store.expired == 3


def test_a_full_store_refuses_until_sessions_expire_or_close():
    clock = Clock()
    store = SessionStore(max_sessions=2, idle_s=10.0, clock=clock)
    first, second = store.add(_session()), store.add(_session())
    with pytest.raises(OverloadedError):
        store.add(_session())
    store.close(first.id)
    with pytest.raises(NotFoundError):
        store.close(first.id)
    store.add(_session())
    clock.now = 10.5  # both open ones idle: the next add drops them first
    store.add(_session())
    assert len(store) == 1 and store.expired == 2
    with pytest.raises(NotFoundError):
        store.get(second.id)
