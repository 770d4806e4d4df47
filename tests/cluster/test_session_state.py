"""Session state as bytes (diffnav_server.engine.session_state), without Ray: a session resumed from
its bytes in another engine replans exactly as the original would; and a plain `diffnav serve`
never imports Ray."""

import subprocess
import sys

import numpy as np
import pytest
from cluster.helpers import scene
from diffnav_server import schemas
from diffnav_server.engine import Engine, Pose, Scan
from diffnav_server.engine import session_state as state
from diffnav_server.service import occupancy_map
from pydantic import TypeAdapter

SCENE = scene(0)


def engine_scan() -> Scan:
    return Scan(np.array([np.nan if r is None else r for r in SCENE["scan"]["ranges"]], dtype=np.float64))


@pytest.fixture(scope="module")
def engines(tiny_models_dir, tmp_path_factory):
    data = tmp_path_factory.mktemp("state")
    first = Engine.from_dirs(tiny_models_dir, data, batching=False)
    second = Engine.from_dirs(tiny_models_dir, data, batching=False)  # another replica, same data dir
    yield first, second
    first.close()
    second.close()


def test_a_session_resumed_from_its_bytes_replans_as_the_original(engines):
    first, second = engines
    occ = occupancy_map(TypeAdapter(schemas.MapBody).validate_python(SCENE["map"]))
    map_id = first.put_map(occ).map_id  # stored by one replica, found on disk by the other
    goal = Pose(**SCENE["goal"])
    sid, _ = first.open_session(map_id, engine_scan(), goal, num_samples=8, steps=2, seed=7)
    original = first.sessions.get(sid)
    first.replan(sid, engine_scan(), np.array([0.01, 0.0, 0.0]))
    blob = state.dumps(original)
    assert len(blob) < 16_384  # small: it travels with every replan
    resumed = state.loads(blob)
    assert resumed.id == sid and resumed.seq == 1 and resumed.map_id == map_id
    np.testing.assert_array_equal(resumed.path, original.path)
    np.testing.assert_array_equal(resumed.modes.weights, original.modes.weights)
    second.sessions.add(resumed)
    for k in range(3):  # the same inputs, the same answers: the noise stream continues where it stopped
        odo = np.array([0.01 * k, 0.0, 0.01])
        a, b = first.replan(sid, engine_scan(), odo), second.replan(sid, engine_scan(), odo)
        assert a.seq == b.seq == k + 2
        assert [(p.x, p.y, p.theta) for p in a.path] == [(p.x, p.y, p.theta) for p in b.path]


def test_state_of_another_version_is_refused(engines):
    first, _ = engines
    occ = occupancy_map(TypeAdapter(schemas.MapBody).validate_python(SCENE["map"]))
    sid, _ = first.open_session(occ, engine_scan(), Pose(**SCENE["goal"]), num_samples=4, steps=1)
    import pickle

    version, fields = pickle.loads(state.dumps(first.sessions.get(sid)))
    assert fields["map_ref"].content_id() == occ.content_id()  # an inline map travels with its session
    with pytest.raises(ValueError, match="version"):
        state.loads(pickle.dumps((version + 1, fields)))


def test_plain_serve_never_imports_ray():
    code = (
        "import sys, diffnav_server.app, diffnav_server.cli, diffnav_server.grpc_service, "
        "diffnav_server.rest, diffnav_server.service\n"
        "print(sorted(m for m in ('ray', 'torch') if m in sys.modules))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip() == "[]"
