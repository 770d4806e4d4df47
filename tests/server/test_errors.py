"""Every error status of the contract, with its error body (REST) or status code (gRPC)."""

import math

import grpc
import httpx
import pytest
from diffnav_client import DiffnavError
from diffnav_client.load import synthetic_scenario
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc

SCENE = synthetic_scenario()
JSON = {"content-type": "application/json"}


@pytest.fixture(scope="module")
def map_id(rest):
    return rest.put_map(SCENE["map"]).map_id


def plan_json(map_id: str, **changes) -> dict:
    return {
        "map_id": map_id,
        "scan": SCENE["scan"],
        "goal": SCENE["goal"],
        "num_samples": 4,
        "steps": 1,
        **changes,
    }


def assert_error(response: httpx.Response, status: int, code: str) -> dict:
    assert response.status_code == status, response.text
    body = response.json()
    assert set(body) == {"error"} and body["error"]["code"] == code and body["error"]["message"]
    return body


def test_400_malformed_body(server):
    for content in (b'{"map_id": ', b"not json", b""):
        assert_error(
            httpx.post(server.url + "/v1/plan", content=content, headers=JSON), 400, "malformed_body"
        )


def test_404_unknown_things(server, map_id):
    assert_error(httpx.get(server.url + "/v1/no/such/route"), 404, "not_found")
    assert_error(httpx.get(server.url + "/v1/maps/0000"), 404, "not_found")
    assert_error(httpx.post(server.url + "/v1/plan", json=plan_json("0000")), 404, "not_found")
    assert_error(
        httpx.post(server.url + "/v1/plan", json=plan_json(map_id, model="nope@1")), 404, "not_found"
    )
    assert_error(
        httpx.post(server.url + "/v1/sessions/0000/replan", json={"scan": SCENE["scan"]}), 404, "not_found"
    )
    assert_error(httpx.delete(server.url + "/v1/sessions/0000"), 404, "not_found")


def test_413_too_large(server):
    wide = {
        "width": 4097,
        "height": 1,
        "resolution": 0.05,
        "origin": {"x": 0, "y": 0, "theta": 0},
        "data": [0] * 4097,
    }
    assert_error(httpx.post(server.url + "/v1/maps", json=wide), 413, "too_large")
    # the server runs with --max-body-mb 4: refused from Content-Length, before parsing
    big = b'{"width": 1, "data": [' + b"0," * (3 << 20) + b"0]}"
    assert_error(httpx.post(server.url + "/v1/maps", content=big, headers=JSON), 413, "too_large")

    def chunks():  # no Content-Length: counted while streaming
        for _ in range(5):
            yield b" " * (1 << 20)

    assert_error(httpx.post(server.url + "/v1/maps", content=chunks(), headers=JSON), 413, "too_large")


@pytest.mark.parametrize("literal", [b"NaN", b"Infinity", b"-Infinity", b"1e999"])
def test_422_non_finite_numbers(server, map_id, literal):
    scan = b'{"ranges": [1.0, ' + literal + b", 2.0]}"
    body = b'{"map_id": "%s", "scan": %s, "goal": {"x": 1, "y": 1, "theta": 0}}' % (map_id.encode(), scan)
    assert_error(httpx.post(server.url + "/v1/plan", content=body, headers=JSON), 422, "invalid")
    goal = b'{"map_id": "%s", "scan": {"ranges": [1.0]}, "goal": {"x": %s, "y": 1, "theta": 0}}' % (
        map_id.encode(),
        literal,
    )
    assert_error(httpx.post(server.url + "/v1/localize", content=goal, headers=JSON), 422, "invalid")


def test_422_invalid_values(server, map_id):
    url = server.url + "/v1/plan"
    for bad in (
        {"num_samples": 0},
        {"num_samples": 100000},
        {"steps": 0},
        {"steps": 1000},
        {"seed": -1},
        {"selection": "best"},
        {"scan": {"ranges": []}},
        {"scan": {"ranges": "x"}},
        {"goal": {"x": 1}},
        {"scan": {"ranges": [1.0] * 16, "angle_increment": 0.01}},
    ):
        assert_error(httpx.post(url, json=plan_json(map_id, **bad)), 422, "invalid")
    assert_error(httpx.post(url, json={**plan_json(map_id), "map": SCENE["map"]}), 422, "invalid")  # both
    assert_error(
        httpx.post(url, json={k: v for k, v in plan_json(map_id).items() if k != "map_id"}), 422, "invalid"
    )
    grid = {**SCENE["map"], "data": SCENE["map"]["data"][:-1]}
    assert_error(httpx.post(server.url + "/v1/maps", json=grid), 422, "invalid")
    assert_error(
        httpx.post(server.url + "/v1/maps", json={**SCENE["map"], "origin": {"x": 0, "y": 0, "theta": 1}}),
        422,
        "invalid",
    )
    assert_error(
        httpx.post(
            server.url + "/v1/maps",
            json={"image_base64": "aGVsbG8=", "resolution": 0.05, "origin": [0, 0, 0]},
        ),
        422,
        "invalid",
    )


def test_429_session_cap_with_retry_after(server, rest, map_id):
    """The server runs with --max-sessions 8: the 9th open session is refused, then freed by a close."""
    opened, refused = [], None
    try:
        for _ in range(9):
            r = httpx.post(server.url + "/v1/sessions", json=plan_json(map_id))
            if r.status_code != 201:
                refused = r
                break
            opened.append(r.json()["session_id"])
        assert refused is not None, "the session cap was never reached"
        assert_error(refused, 429, "overloaded")
        assert int(refused.headers["Retry-After"]) >= 1
        assert len(opened) <= 8
        with pytest.raises(DiffnavError) as e:
            rest.replan_session(map_id, SCENE["goal"], SCENE["scan"], num_samples=4, steps=1)
        assert e.value.status == 429 and e.value.retry_after >= 1
    finally:
        for session_id in opened:
            httpx.delete(f"{server.url}/v1/sessions/{session_id}")
    assert httpx.post(server.url + "/v1/sessions", json=plan_json(map_id)).status_code == 201


def test_grpc_status_codes(server, grpc_client, map_id):
    def status_of(call) -> DiffnavError:
        with pytest.raises(DiffnavError) as e:
            call()
        return e.value

    e = status_of(lambda: grpc_client.get_map("0000"))
    assert (e.grpc_status, e.status, e.code) == ("NOT_FOUND", 404, "not_found")
    e = status_of(lambda: grpc_client.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=100000))
    assert e.grpc_status == "INVALID_ARGUMENT"
    wide = {"width": 4097, "height": 1, "resolution": 0.05, "origin": {"x": 0, "y": 0}, "data": [0] * 4097}
    e = status_of(lambda: grpc_client.put_map(wide))
    assert (e.grpc_status, e.status, e.code) == ("RESOURCE_EXHAUSTED", 413, "too_large")
    goal = pb.Pose(x=1.0, y=1.0)
    with grpc.insecure_channel(server.grpc) as channel:
        stub = pb_grpc.NavigationStub(channel)
        for bad in (
            pb.PlanRequest(scan=pb.Scan(ranges=[1.0]), goal=goal),  # no map
            pb.PlanRequest(map_id=map_id, scan=pb.Scan(ranges=[1.0, math.nan]), goal=goal),
            pb.PlanRequest(map_id=map_id, scan=pb.Scan(ranges=[1.0]), goal=pb.Pose(x=math.inf)),
            pb.PlanRequest(map_id=map_id, scan=pb.Scan(ranges=[1.0], range_max=math.nan), goal=goal),
        ):
            with pytest.raises(grpc.RpcError) as raw:
                stub.Plan(bad)
            assert raw.value.code() == grpc.StatusCode.INVALID_ARGUMENT
            assert dict(raw.value.trailing_metadata())["diffnav-error-code"] == "invalid"


def test_server_survives_bad_requests(rest, map_id):
    """After all of the above, stored maps and normal answers are intact."""
    assert rest.get_map(map_id).map_id == map_id
    assert len(rest.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1).path) == 32
