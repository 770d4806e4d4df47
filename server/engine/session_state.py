"""A replanning session as bytes, so any process of the server can resume it.

Why: with several engine replicas (diffnav_server.cluster) no replica owns a session. The front
keeps each session's state (a few KiB: last path, estimate, modes, goal, the noise stream's
state, the opening plan's options, the map) and sends it with every replan to whichever replica
holds the map; the replica answers with the new state. A replica killed mid-session loses nothing:
the next replan resumes from the last state on another replica.

The format is a versioned pickle of plain values (numpy arrays, the generator's
`bit_generator.state` dict, the engine's frozen dataclasses): the bytes never leave the server's
own processes, and a state written by another version is refused rather than misread.
"""

import pickle
from dataclasses import fields

import numpy as np
from diffnav_server.engine.replanning import Session

from diffnav.diffusion.posterior import Modes

VERSION = 1
# Every Session field travels but these: a generator is rebuilt from its state (portable across
# numpy builds, where a pickled Generator is not promised to be), modes as their arrays, and a
# lock and an idle clock belong to one process. A field added to Session travels with no change here.
APART = ("rng", "modes", "lock", "last_used")
PLAIN = tuple(f.name for f in fields(Session) if f.name not in APART)


def dumps(session: Session) -> bytes:
    """The session's state as bytes (its lock and idle clock stay behind)."""
    bit_generator = session.rng.bit_generator
    state = {name: getattr(session, name) for name in PLAIN}
    state["modes"] = (
        session.modes.poses,
        session.modes.weights,
        session.modes.spreads,
        session.modes.members,
    )
    state["rng"] = (type(bit_generator).__name__, bit_generator.state)
    return pickle.dumps((VERSION, state), protocol=pickle.HIGHEST_PROTOCOL)


def loads(blob: bytes) -> Session:
    """A session from `dumps`' bytes: the same state, the noise stream where it stopped."""
    version, state = pickle.loads(blob)
    if version != VERSION:
        raise ValueError(f"session state version {version}, this server reads {VERSION}")
    kind, rng_state = state.pop("rng")
    bit_generator = getattr(np.random, kind)()
    bit_generator.state = rng_state
    modes = Modes(*state.pop("modes"))
    return Session(**state, modes=modes, rng=np.random.Generator(bit_generator))
