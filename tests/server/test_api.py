"""Every endpoint of the contract against a real server, over REST and gRPC, through the SDK."""

import base64
import io
import math

import httpx
import numpy as np
import pytest
from diffnav_client import DiffnavClient, DiffnavError, Odometry, Pose
from diffnav_client.load import synthetic_scenario
from PIL import Image

SCENE = synthetic_scenario()


def as_map_server(grid_body: dict) -> dict:
    """The same map in the map_server form: black = occupied, image top row = largest y."""
    occupied = np.array(grid_body["data"]).reshape(grid_body["height"], grid_body["width"]) >= 50
    buffer = io.BytesIO()
    Image.fromarray(np.where(occupied, 0, 254).astype(np.uint8)[::-1], mode="L").save(buffer, format="PNG")
    origin = grid_body["origin"]
    return {
        "image_base64": base64.b64encode(buffer.getvalue()).decode(),
        "resolution": grid_body["resolution"],
        "origin": [origin["x"], origin["y"], 0.0],
        "negate": 0,
        "occupied_thresh": 0.65,
        "free_thresh": 0.196,
    }


@pytest.fixture(scope="module")
def map_id(rest):
    return rest.put_map(SCENE["map"]).map_id


@pytest.fixture(params=["rest", "grpc"])
def client(request, rest, grpc_client) -> DiffnavClient:
    return rest if request.param == "rest" else grpc_client


def assert_wrapped(theta: float):
    assert -math.pi < theta <= math.pi


def test_health_ready_and_models(server, client):
    assert httpx.get(server.url + "/healthz").status_code == 200
    assert client.ready()
    models = {f"{m.name}@{m.version}": m for m in client.models()}
    assert set(models) == {"joint@test", "localizer@test"}
    joint = models["joint@test"]
    assert (
        joint.default
        and joint.kind == "joint"
        and (joint.map_size, joint.num_rays, joint.horizon) == (64, 64, 32)
    )
    assert models["localizer@test"].kind == "localizer"


def test_maps_both_forms_same_id(client):
    grid = client.put_map(SCENE["map"])
    assert (grid.width, grid.height, grid.resolution) == (64, 64, 0.05)
    assert grid.origin == Pose(0.0, 0.0, 0.0)
    assert client.put_map(SCENE["map"]).map_id == grid.map_id  # content-derived id
    assert client.put_map(as_map_server(SCENE["map"])).map_id == grid.map_id
    assert client.get_map(grid.map_id) == grid


def test_delete_map(client):
    occupied = np.zeros((5, 9), dtype=bool)
    occupied[2, 3] = True
    from diffnav_client import occupancy_grid

    info = client.put_map(occupancy_grid(occupied, 0.1, origin=(-0.3, 1.2)))
    assert (info.width, info.height, info.origin.x, info.origin.y) == (9, 5, -0.3, 1.2)
    client.delete_map(info.map_id)
    with pytest.raises(DiffnavError) as e:
        client.get_map(info.map_id)
    assert (e.value.status, e.value.code) == (404, "not_found")
    with pytest.raises(DiffnavError) as e:
        client.delete_map(info.map_id)
    assert e.value.status == 404


def test_localize(client, map_id):
    kde = dict(num_samples=16, steps=3, seed=5, selection="kde")
    result = client.localize(map_id, SCENE["scan"], return_samples=True, **kde)
    assert result.model == "localizer@test"
    assert len(result.samples) == 16 and all(s.density >= 0 for s in result.samples)
    assert_wrapped(result.pose.theta)
    # "kde": the answer is the most probable sample
    best = max(result.samples, key=lambda s: s.density)
    assert (best.x, best.y, best.theta) == pytest.approx((result.pose.x, result.pose.y, result.pose.theta))
    again = client.localize(map_id, SCENE["scan"], **kde)
    assert again.pose == result.pose and again.samples is None
    # the default (posterior) rule: modes with weights summing to 1, the pose in the heaviest
    default = client.localize(map_id, SCENE["scan"], num_samples=16, steps=3, seed=5)
    weights = [m.weight for m in default.modes]
    assert default.confidence == weights[0] == max(weights) and sum(weights) == pytest.approx(1.0)
    gaps = [math.hypot(m.pose.x - default.pose.x, m.pose.y - default.pose.y) for m in default.modes]
    assert gaps[0] == min(gaps)


def test_plan(client, map_id):
    goal = SCENE["goal"]
    result = client.plan(map_id, SCENE["scan"], goal, num_samples=8, steps=2, seed=3, return_candidates=True)
    assert result.model == "joint@test"
    assert len(result.path) == 32 and result.path[0] == result.start
    assert isinstance(result.collision_free, bool)
    assert len(result.candidates) == 8 and all(len(c) == 32 for c in result.candidates)
    for pose in result.path:
        assert_wrapped(pose.theta)
    inline = client.plan(SCENE["map"], SCENE["scan"], goal, num_samples=8, steps=2, seed=3)
    assert inline.path == result.path and inline.candidates is None


def test_same_answer_over_both_transports(rest, grpc_client, map_id):
    args = dict(num_samples=8, steps=2, seed=11)
    assert (
        rest.plan(map_id, SCENE["scan"], SCENE["goal"], **args).path
        == grpc_client.plan(map_id, SCENE["scan"], SCENE["goal"], **args).path
    )
    for selection in ("kde", "scan"):
        assert (
            rest.localize(map_id, SCENE["scan"], selection=selection, **args).pose
            == grpc_client.localize(map_id, SCENE["scan"], selection=selection, **args).pose
        )


def test_replan_session(client, map_id):
    with client.replan_session(
        map_id, SCENE["goal"], SCENE["scan"], num_samples=8, steps=2, seed=1
    ) as session:
        assert session.session_id and len(session.initial.path) == 32
        first = session.replan(SCENE["scan"], Odometry(0.02, 0.0, 0.0))
        second = session.replan(SCENE["scan"], None)
        assert (first.seq, second.seq) == (1, 2)
        assert len(first.path) == 32 and first.path[0] == first.start
    with pytest.raises(DiffnavError) as e:
        session.replan(SCENE["scan"])
    assert e.value.status == 404


def test_closed_rest_session_is_gone(server, rest, map_id):
    session = rest.replan_session(map_id, SCENE["goal"], SCENE["scan"], num_samples=4, steps=1, seed=0)
    session.close()
    r = httpx.post(f"{server.url}/v1/sessions/{session.session_id}/replan", json={"scan": SCENE["scan"]})
    assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
    assert httpx.delete(f"{server.url}/v1/sessions/{session.session_id}").status_code == 404


def test_openapi_docs_cover_the_contract(server):
    assert httpx.get(server.url + "/docs").status_code == 200
    paths = httpx.get(server.url + "/openapi.json").json()["paths"]
    expected = {
        "/v1/maps": {"post"},
        "/v1/maps/{map_id}": {"get", "delete"},
        "/v1/localize": {"post"},
        "/v1/plan": {"post"},
        "/v1/sessions": {"post"},
        "/v1/sessions/{session_id}/replan": {"post"},
        "/v1/sessions/{session_id}": {"delete"},
        "/v1/models": {"get"},
        "/healthz": {"get"},
        "/readyz": {"get"},
        "/metrics": {"get"},
    }
    for path, methods in expected.items():
        assert methods <= set(paths[path]), path
