"""The wire contract (shared/spec/API.md) as an outside client sees it: raw httpx with plain JSON
(and raw gRPC stubs), no project SDK. Each test names the contract sentences it checks.

The models are tiny random-init bundles, so answers are not good answers; what is checked is
everything a client can rely on whatever the weights: shapes, defaults, determinism, frames,
error statuses and bodies, and state kept across bad requests.
"""

import base64
import io
import json
import math
import struct
import time
import zlib

import grpc
import numpy as np
import pytest
from diffnav_server.proto import diffnav_pb2 as pb
from diffnav_server.proto import diffnav_pb2_grpc as pb_grpc
from grpc_health.v1 import health_pb2, health_pb2_grpc
from PIL import Image
from prometheus_client.parser import text_string_to_metric_families
from repo_paths import NAV2_MAPS

from tests.server.conftest import ServerProcess

MAPS = NAV2_MAPS
JSON = {"content-type": "application/json"}
FAST = {"num_samples": 8, "steps": 2}  # keeps every request cheap on a busy CPU


def grid_map(values: np.ndarray, resolution=0.1, x=-2.0, y=-1.5) -> dict:
    """OccupancyGrid form of a (H, W) array whose row 0 is the bottom row."""
    height, width = values.shape
    return {
        "width": width,
        "height": height,
        "resolution": resolution,
        "origin": {"x": x, "y": y, "theta": 0.0},
        "data": [int(v) for v in values.ravel()],
    }


def room() -> np.ndarray:
    """A 30x40 room (non-square): walls of 100, a box of 50, unknown strips of -1, free 0..49."""
    v = np.zeros((30, 40), dtype=int)
    v[[0, -1], :] = 100
    v[:, [0, -1]] = 100
    v[10:14, 25:30] = 50
    v[20:22, 5:12] = -1
    v[5:7, 5:9] = 49
    return v


ROOM = grid_map(room())
SCAN = {"ranges": [1.0 + 0.01 * k for k in range(64)]}
GOAL = {"x": 1.0, "y": 0.5, "theta": 0.3}


def pgm_bytes(path: str) -> bytes:
    with open(path, "rb") as f:
        return f.read()


def image_map(raw: bytes, resolution=0.05, origin=(0.0, 0.0, 0.0), **fields) -> dict:
    return {
        "image_base64": base64.b64encode(raw).decode(),
        "resolution": resolution,
        "origin": list(origin),
        **fields,
    }


def encode(pixels: np.ndarray, fmt: str) -> bytes:
    buffer = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8), mode="L").save(buffer, format=fmt)  # PPM of L = PGM
    return buffer.getvalue()


def assert_error(r, status: int) -> dict:
    """The contract's error body: {"error": {"code": str, "message": str}} with the given status."""
    assert r.status_code == status, (r.status_code, r.text[:500])
    body = r.json()
    assert set(body) == {"error"}, body
    assert isinstance(body["error"]["code"], str) and body["error"]["code"]
    assert isinstance(body["error"]["message"], str) and body["error"]["message"]
    return body["error"]


def assert_error_response(r, status: int):
    assert_error(r, status)
    return r


def assert_pose(p: dict) -> None:
    """A pose: finite x, y and theta wrapped to (-pi, pi]."""
    assert {"x", "y", "theta"} <= set(p), p
    assert all(isinstance(p[k], float | int) and math.isfinite(p[k]) for k in ("x", "y", "theta")), p
    assert -math.pi < p["theta"] <= math.pi, p


def assert_timing(t) -> None:
    assert isinstance(t, dict) and all(isinstance(v, float | int) and math.isfinite(v) for v in t.values())


def assert_plan(body: dict) -> None:
    """The plan response's fields; path[0] is the start."""
    assert {"path", "start", "collision_free", "candidates", "model", "timing_ms"} <= set(body), body
    assert len(body["path"]) >= 2
    for p in body["path"]:
        assert_pose(p)
    assert_pose(body["start"])
    assert body["path"][0] == body["start"]
    assert isinstance(body["collision_free"], bool)
    assert isinstance(body["model"], str) and "@" in body["model"]
    assert_timing(body["timing_ms"])
    assert_modes(body, body["start"])


def assert_localize(body: dict) -> None:
    assert {"pose", "samples", "model", "timing_ms"} <= set(body), body
    assert_pose(body["pose"])
    assert isinstance(body["model"], str) and "@" in body["model"]
    assert_timing(body["timing_ms"])
    assert_modes(body, body["pose"])


def assert_modes(body: dict, pose: dict) -> None:
    """v1.1 modes: at most 8, heaviest first, weights summing to 1, confidence = the first weight,
    spreads >= 0, and the answer's pose nearer modes[0] than any other mode."""
    modes = body["modes"]
    assert 1 <= len(modes) <= 8
    weights = [m["weight"] for m in modes]
    assert abs(sum(weights) - 1.0) < 1e-9 and all(w >= 0 for w in weights)
    assert weights == sorted(weights, reverse=True)
    assert body["confidence"] == weights[0]
    for m in modes:
        assert_pose({k: m[k] for k in ("x", "y", "theta")})
        assert all(m["spread"][k] >= 0 for k in ("x", "y", "theta"))
    gaps = [math.hypot(m["x"] - pose["x"], m["y"] - pose["y"]) for m in modes]
    assert gaps[0] == min(gaps)


def touches(path: list[dict], grid: np.ndarray, resolution: float, x0: float, y0: float) -> bool:
    """Independent check: does the polyline through the path's poses enter an obstacle cell?

    `grid` (H, W) bool, row 0 at y0. Outside the map is free. Sampled every 1/8 cell.
    """
    xy = np.array([[p["x"], p["y"]] for p in path])
    for a, b in zip(xy[:-1], xy[1:], strict=True):
        n = max(2, int(np.ceil(np.linalg.norm(b - a) / resolution * 8)) + 1)
        pts = a + np.linspace(0.0, 1.0, n)[:, None] * (b - a)
        col = np.floor((pts[:, 0] - x0) / resolution).astype(int)
        row = np.floor((pts[:, 1] - y0) / resolution).astype(int)
        inside = (col >= 0) & (col < grid.shape[1]) & (row >= 0) & (row < grid.shape[0])
        if grid[row[inside], col[inside]].any():
            return True
    return False


def dilate(grid: np.ndarray) -> np.ndarray:
    """Obstacles grown by one cell (8-neighbourhood), to keep away from cell-boundary ambiguity."""
    padded = np.pad(grid, 1)
    out = np.zeros_like(grid)
    for di in (0, 1, 2):
        for dj in (0, 1, 2):
            out |= padded[di : di + grid.shape[0], dj : dj + grid.shape[1]]
    return out


def check_collision_free(body: dict, grid: np.ndarray, resolution: float, x0: float, y0: float) -> None:
    """`collision_free` says whether the path keeps out of every obstacle cell of the posted map."""
    path = body["path"]
    vertex_hit = any(
        0 <= (c := math.floor((p["x"] - x0) / resolution)) < grid.shape[1]
        and 0 <= (r := math.floor((p["y"] - y0) / resolution)) < grid.shape[0]
        and grid[r, c]
        for p in path
    )
    if vertex_hit:
        assert body["collision_free"] is False
    if not touches(path, dilate(grid), resolution, x0, y0):
        assert body["collision_free"] is True


# --- service endpoints --------------------------------------------------------------------------


def test_service_endpoints(http):
    """/healthz 200, /readyz 200 once loaded, /v1/models fields, /metrics in Prometheus text."""
    assert http.get("/healthz").status_code == 200
    assert http.get("/readyz").status_code == 200
    r = http.get("/v1/models")
    assert r.status_code == 200
    models = r.json()["models"]
    assert len(models) == 2
    for m in models:
        assert {"name", "version", "kind", "map_size", "num_rays", "horizon", "default"} <= set(m)
        assert isinstance(m["default"], bool) and isinstance(m["name"], str) and isinstance(m["version"], str)
        assert all(isinstance(m[k], int) and m[k] > 0 for k in ("map_size", "num_rays", "horizon"))
    assert sum(m["default"] for m in models) == 1
    assert {m["kind"] for m in models} == {"joint", "localizer"}
    r = http.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    families = {f.name for f in text_string_to_metric_families(r.text)}
    assert families and any(name.startswith("diffnav_") for name in families)


# --- maps ---------------------------------------------------------------------------------------


def test_grid_map_lifecycle(http):
    """POST 201 + documented fields; same map twice, same id; GET metadata; DELETE 204 then 404."""
    values = room()
    values[2, 2] = 100  # a map of its own, so deleting it touches no other test
    body = grid_map(values)
    r = http.post("/v1/maps", json=body)
    assert r.status_code == 201, r.text
    info = r.json()
    assert {"map_id", "width", "height", "resolution", "origin"} <= set(info)
    assert isinstance(info["map_id"], str) and info["map_id"]
    assert (info["width"], info["height"], info["resolution"]) == (40, 30, 0.1)
    assert (info["origin"]["x"], info["origin"]["y"], info["origin"]["theta"]) == (-2.0, -1.5, 0.0)
    again = http.post("/v1/maps", json=body)
    assert again.status_code == 201 and again.json()["map_id"] == info["map_id"]
    other = http.post("/v1/maps", json=ROOM).json()["map_id"]
    assert other != info["map_id"]  # different content, different id
    r = http.get(f"/v1/maps/{info['map_id']}")
    assert r.status_code == 200 and r.json() == info
    r = http.delete(f"/v1/maps/{info['map_id']}")
    assert r.status_code == 204 and r.content == b""
    assert_error(http.get(f"/v1/maps/{info['map_id']}"), 404)
    assert_error(http.delete(f"/v1/maps/{info['map_id']}"), 404)
    assert_error(http.post("/v1/localize", json={"map_id": info["map_id"], "scan": SCAN, **FAST}), 404)
    assert http.get(f"/v1/maps/{other}").status_code == 200  # the other map is untouched


def test_grid_values_unknown_and_threshold(http):
    """-1 is unknown = free, values >= 50 are obstacles: checked through `collision_free`."""
    for fill, obstacle in ((-1, False), (0, False), (49, False), (50, True), (100, True)):
        values = np.full((20, 20), fill)
        seen = []
        for seed in range(3):
            body = {"map": grid_map(values), "scan": SCAN, "goal": GOAL, "seed": seed, **FAST}
            r = http.post("/v1/plan", json=body)
            assert r.status_code == 200, r.text
            plan = r.json()
            assert_plan(plan)
            check_collision_free(plan, values >= 50, 0.1, -2.0, -1.5)
            if not obstacle:
                assert plan["collision_free"] is True  # a map without obstacles cannot be hit
            seen.append(plan["collision_free"])
        if obstacle:  # paths of a random model on a 2 m map stay on it at least once in 3 seeds
            assert not all(seen)


def test_map_server_pgm_and_png(http):
    """map_server form from a real PGM, and the same image as PNG: same map, same id, and the
    image's top row is the map's largest y (same id as the flipped OccupancyGrid)."""
    raw = pgm_bytes(f"{MAPS}/smoothers_world.pgm")
    body = image_map(raw, 0.05, (0.0, 0.0, 0.0), negate=0, occupied_thresh=0.65, free_thresh=0.196)
    r = http.post("/v1/maps", json=body)
    assert r.status_code == 201, r.text
    info = r.json()
    pixels = np.asarray(Image.open(io.BytesIO(raw)).convert("L"))
    assert (info["width"], info["height"]) == (pixels.shape[1], pixels.shape[0]) == (300, 300)
    assert info["resolution"] == 0.05 and info["origin"] == {"x": 0.0, "y": 0.0, "theta": 0.0}
    png = http.post(
        "/v1/maps", json={**body, "image_base64": base64.b64encode(encode(pixels, "PNG")).decode()}
    )
    assert png.status_code == 201 and png.json()["map_id"] == info["map_id"]
    wrapped = base64.encodebytes(raw).decode()  # MIME base64, a line break every 76 characters
    assert "\n" in wrapped
    assert http.post("/v1/maps", json={**body, "image_base64": wrapped}).json()["map_id"] == info["map_id"]
    obstacles = np.flipud((255.0 - pixels) / 255.0 > 0.65)  # map_server trinary, row 0 at the bottom
    as_grid = grid_map(np.where(obstacles, 100, 0), 0.05, 0.0, 0.0)
    assert http.post("/v1/maps", json=as_grid).json()["map_id"] == info["map_id"]

    # a small asymmetric image: a black top-left pixel is the cell at the largest y, smallest x
    img = np.full((3, 5), 254)
    img[0, 0] = 0
    cells = np.zeros((3, 5), dtype=int)
    cells[2, 0] = 100
    for fmt in ("PPM", "PNG"):
        got = http.post("/v1/maps", json=image_map(encode(img, fmt), 0.1, (1.0, 2.0, 0.0)))
        assert got.status_code == 201, got.text
        assert (
            got.json()["map_id"]
            == http.post("/v1/maps", json=grid_map(cells, 0.1, 1.0, 2.0)).json()["map_id"]
        )
    negated = image_map(encode(255 - img, "PNG"), 0.1, (1.0, 2.0, 0.0), negate=1)
    assert http.post("/v1/maps", json=negated).json()["map_id"] == got.json()["map_id"]

    # plan on the real map by id: collision_free against the map's own cells
    for seed in (0, 1):
        r = http.post(
            "/v1/plan", json={"map_id": info["map_id"], "scan": SCAN, "goal": GOAL, "seed": seed, **FAST}
        )
        assert r.status_code == 200, r.text
        assert_plan(r.json())
        check_collision_free(r.json(), obstacles, 0.05, 0.0, 0.0)


# --- localize and plan ----------------------------------------------------------------------------


@pytest.fixture(scope="module")
def room_id(server):
    import httpx

    r = httpx.post(server.url + "/v1/maps", json=ROOM, timeout=30.0)
    assert r.status_code == 201
    return r.json()["map_id"]


def test_localize_fields_and_forms(http, room_id):
    """localize by map_id and with an inline map (same answer), samples only when asked."""
    body = {"map_id": room_id, "scan": SCAN, "seed": 3, **FAST}
    r = http.post("/v1/localize", json=body)
    assert r.status_code == 200, r.text
    by_id = r.json()
    assert_localize(by_id)
    assert by_id["samples"] is None
    inline = http.post("/v1/localize", json={"map": ROOM, "scan": SCAN, "seed": 3, **FAST}).json()
    assert inline["pose"] == by_id["pose"]
    r = http.post("/v1/localize", json={**body, "return_samples": True, "selection": "kde"})
    samples = r.json()["samples"]
    assert len(samples) == FAST["num_samples"]
    for s in samples:
        assert_pose(s)
        assert isinstance(s["density"], float) and math.isfinite(s["density"])
    assert r.json()["pose"] in [{k: s[k] for k in ("x", "y", "theta")} for s in samples]
    # "kde": pose = the most probable sample: on a map without obstacles every sample counts
    empty = grid_map(np.zeros((20, 20), dtype=int))
    kde = {"seed": 3, **FAST, "return_samples": True, "selection": "kde"}
    r = http.post("/v1/localize", json={"map": empty, "scan": SCAN, **kde})
    best = max(r.json()["samples"], key=lambda s: s["density"])
    assert r.json()["pose"] == {k: best[k] for k in ("x", "y", "theta")}


def test_plan_fields_and_forms(http, room_id):
    """plan by map_id and inline; path[0] == start; candidates only when asked; collision_free."""
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "seed": 5, **FAST}
    r = http.post("/v1/plan", json=body)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert_plan(plan)
    assert plan["candidates"] is None
    check_collision_free(plan, room() >= 50, 0.1, -2.0, -1.5)
    inline = http.post("/v1/plan", json={**{k: v for k, v in body.items() if k != "map_id"}, "map": ROOM})
    assert inline.json()["path"] == plan["path"]
    with_candidates = http.post("/v1/plan", json={**body, "return_candidates": True}).json()
    candidates = with_candidates["candidates"]
    assert len(candidates) == FAST["num_samples"]
    for c in candidates:
        assert len(c) == len(plan["path"])
        for p in c:
            assert_pose(p)
    assert with_candidates["path"] == plan["path"]
    # theta of the goal may be any finite angle; every returned theta is wrapped
    far = http.post("/v1/plan", json={**body, "goal": {"x": 1.0, "y": 0.5, "theta": 100.0}})
    assert far.status_code == 200
    assert_plan(far.json())


def test_seed_determinism(http, room_id):
    """With a fixed seed the answer is the same on every call; another seed, another answer."""
    loc = {"map_id": room_id, "scan": SCAN, "seed": 11, **FAST}
    answers = [http.post("/v1/localize", json=loc).json()["pose"] for _ in range(2)]
    assert answers[0] == answers[1]
    assert http.post("/v1/localize", json={**loc, "seed": 12}).json()["pose"] != answers[0]
    plan = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "seed": 11, **FAST}
    paths = [http.post("/v1/plan", json=plan).json()["path"] for _ in range(2)]
    assert paths[0] == paths[1]
    assert http.post("/v1/plan", json={**plan, "seed": 12}).json()["path"] != paths[0]
    # seed null (or absent) is accepted and samples afresh
    assert http.post("/v1/localize", json={**loc, "seed": None}).status_code == 200


def test_documented_defaults(http, room_id):
    """Omitted fields mean their documented defaults: num_samples 64, steps 10 (localize) / 5 (plan),
    angle_min 0, angle_increment 2*pi/len(ranges), range_max infinity, return_* false."""

    def pose(**body):
        r = http.post("/v1/localize", json={"map_id": room_id, "seed": 1, **body})
        assert r.status_code == 200, r.text
        return r.json()

    base = pose(scan=SCAN)
    assert base["samples"] is None
    explicit = {
        "ranges": SCAN["ranges"],
        "angle_min": 0.0,
        "angle_increment": 2 * math.pi / 64,
        "range_max": 1e300,
    }
    assert pose(scan=explicit, num_samples=64, steps=10, return_samples=False)["pose"] == base["pose"]
    assert pose(scan=SCAN, num_samples=64, steps=9)["pose"] != base["pose"]  # steps matters
    assert len(pose(scan=SCAN, return_samples=True)["samples"]) == 64

    def path(**body):
        r = http.post("/v1/plan", json={"map_id": room_id, "goal": GOAL, "seed": 1, "num_samples": 8, **body})
        assert r.status_code == 200, r.text
        return r.json()

    base = path(scan=SCAN)
    assert base["candidates"] is None
    assert path(scan=explicit, steps=5, return_candidates=False)["path"] == base["path"]
    assert path(scan=SCAN, steps=4)["path"] != base["path"]
    # ray k points at theta + angle_min + k * angle_increment: other directions, other answer ...
    assert path(scan={**SCAN, "angle_min": 2 * math.pi / 64 * 7})["path"] != base["path"]
    assert path(scan={**SCAN, "angle_increment": -2 * math.pi / 64})["path"] != base["path"]
    # ... and the same rays listed from another start or the other way round, the same answer
    r = SCAN["ranges"]
    rolled = {"ranges": r[7:] + r[:7], "angle_min": 2 * math.pi / 64 * 7}
    assert path(scan=rolled)["path"] == base["path"]
    backwards = {"ranges": [r[-k % 64] for k in range(64)], "angle_increment": -2 * math.pi / 64}
    assert path(scan=backwards)["path"] == base["path"]


def test_no_hit_rays(http, room_id):
    """A ray that hit nothing is null or any value >= range_max; below range_max it is a hit."""

    def answer(ranges, **scan):
        body = {"map_id": room_id, "scan": {"ranges": ranges, **scan}, "goal": GOAL, "seed": 2, **FAST}
        r = http.post("/v1/plan", json=body)
        assert r.status_code == 200, r.text
        return r.json()["path"]

    ranges = list(SCAN["ranges"])
    nulls = [None if k % 4 == 0 else r for k, r in enumerate(ranges)]
    at_max = [3.0 if k % 4 == 0 else r for k, r in enumerate(ranges)]
    over_max = [7.5 if k % 4 == 0 else r for k, r in enumerate(ranges)]
    below = [2.9 if k % 4 == 0 else r for k, r in enumerate(ranges)]
    expected = answer(nulls, range_max=3.0)
    assert answer(at_max, range_max=3.0) == expected
    assert answer(over_max, range_max=3.0) == expected
    assert answer(nulls) == expected  # null is no hit under the default range_max too
    assert answer(below, range_max=3.0) != expected
    assert answer([None] * 64) == answer([10.0] * 64, range_max=10.0)


def test_partial_scan_is_422(http, room_id):
    """A scan whose rays do not cover the full circle is a 422 (these models take full scans)."""
    for scan in (
        {"ranges": [1.0] * 16, "angle_increment": 0.01},
        {"ranges": [1.0] * 64, "angle_increment": math.pi / 64},
    ):
        assert_error(http.post("/v1/localize", json={"map_id": room_id, "scan": scan, **FAST}), 422)
        assert_error(http.post("/v1/plan", json={"map_id": room_id, "scan": scan, "goal": GOAL, **FAST}), 422)


def test_unknown_model_is_404(http, room_id):
    for route, extra in (
        ("/v1/localize", {}),
        ("/v1/plan", {"goal": GOAL}),
        ("/v1/sessions", {"goal": GOAL}),
    ):
        body = {"map_id": room_id, "scan": SCAN, "model": "nope@0", **FAST, **extra}
        assert_error(http.post(route, json=body), 404)
    models = http.get("/v1/models").json()["models"]
    ref = next(f"{m['name']}@{m['version']}" for m in models if m["kind"] == "localizer")
    r = http.post("/v1/localize", json={"map_id": room_id, "scan": SCAN, "model": ref, **FAST})
    assert r.status_code == 200 and r.json()["model"] == ref


# --- sessions -------------------------------------------------------------------------------------


def assert_progress(body: dict) -> None:
    """v1.1 session answers: distance_to_goal is the path's own length; arrived is a bool."""
    assert isinstance(body["arrived"], bool)
    xy = np.array([[p["x"], p["y"]] for p in body["path"]])
    assert body["distance_to_goal"] == pytest.approx(np.hypot(*np.diff(xy, axis=0).T).sum(), abs=1e-6)


def test_session_arrival_and_bad_steps(http, room_id):
    """v1.1: within the goal tolerance a session has arrived and its path goes straight onto the goal
    (never a loop); a scan of another length or an impossible odometry is a 422 that changes nothing."""
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "seed": 4, **FAST}
    far = http.post("/v1/sessions", json={**body, "goal_tolerance": {"xy": 1e-6}}).json()
    assert far["arrived"] is False
    r = http.post("/v1/sessions", json={**body, "goal_tolerance": {"xy": 100.0, "theta": 3.2}})
    assert r.status_code == 201, r.text
    near = r.json()
    assert near["arrived"] is True and len(near["path"]) == 2
    assert near["path"][-1] == pytest.approx(GOAL) and near["path"][0] == near["start"]
    step = http.post(f"/v1/sessions/{near['session_id']}/replan", json={"scan": SCAN}).json()
    assert step["arrived"] is True and len(step["path"]) == 2 and step["seq"] == 1
    sid = far["session_id"]
    assert_error(http.post(f"/v1/sessions/{sid}/replan", json={"scan": {"ranges": SCAN["ranges"] * 2}}), 422)
    huge = {"scan": SCAN, "odometry": {"dx": 1e6, "dy": 0, "dtheta": 0}}
    assert_error(http.post(f"/v1/sessions/{sid}/replan", json=huge), 422)
    assert http.post(f"/v1/sessions/{sid}/replan", json={"scan": SCAN}).json()["seq"] == 1
    for bad in ({"xy": 0}, {"xy": -1}, {"xy": 1, "theta": 0}, {"theta": 1}):
        assert_error(http.post("/v1/sessions", json={**body, "goal_tolerance": bad}), 422)
    assert_error(http.post("/v1/localize", json={"map_id": room_id, "scan": SCAN, "selection": "best"}), 422)


def test_sessions(http, room_id):
    """201 + plan fields + session_id; replans with and without odometry, seq +1 each; DELETE 204;
    then 404; a bad replan changes nothing; inline maps work too."""
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "seed": 4, **FAST}
    r = http.post("/v1/sessions", json=body)
    assert r.status_code == 201, r.text
    opened = r.json()
    assert_plan(opened)
    assert_progress(opened)
    sid = opened["session_id"]
    assert isinstance(sid, str) and sid
    other = http.post("/v1/sessions", json={**body, "map": ROOM, "map_id": None})
    assert other.status_code == 201, other.text
    other_id = other.json()["session_id"]
    assert other_id != sid

    seqs = []
    for odometry in (
        None,
        {"dx": 0.1, "dy": 0.0, "dtheta": 0.05},
        "absent",
        {"dx": 0, "dy": -0.1, "dtheta": 0},
    ):
        step = {"scan": SCAN} if odometry == "absent" else {"scan": SCAN, "odometry": odometry}
        r = http.post(f"/v1/sessions/{sid}/replan", json=step)
        assert r.status_code == 200, r.text
        rep = r.json()
        assert {"path", "start", "collision_free", "seq", "timing_ms"} <= set(rep)
        assert rep["path"][0] == rep["start"]
        for p in rep["path"]:
            assert_pose(p)
        assert isinstance(rep["collision_free"], bool) and isinstance(rep["seq"], int)
        assert_timing(rep["timing_ms"])
        assert_modes(rep, rep["start"])
        assert_progress(rep)
        assert isinstance(rep["relocalized"], bool)
        check_collision_free(rep, room() >= 50, 0.1, -2.0, -1.5)
        seqs.append(rep["seq"])
        bad = http.post(f"/v1/sessions/{sid}/replan", content=b'{"scan": {"ranges": [NaN]}}', headers=JSON)
        assert_error(bad, 422)
    assert seqs == [seqs[0] + k for k in range(4)] and seqs[0] >= 1
    assert_error(
        http.post(f"/v1/sessions/{sid}/replan", json={"scan": {"ranges": [1.0] * 8, "angle_increment": 0.1}}),
        422,
    )
    assert_error(http.post(f"/v1/sessions/{sid}/replan", json={"scan": SCAN, "odometry": {"dx": 1}}), 422)

    r = http.post(f"/v1/sessions/{other_id}/replan", json={"scan": SCAN})
    assert r.status_code == 200 and r.json()["seq"] == 1  # the other session did not move
    assert http.delete(f"/v1/sessions/{sid}").status_code == 204
    assert_error(http.post(f"/v1/sessions/{sid}/replan", json={"scan": SCAN}), 404)
    assert_error(http.delete(f"/v1/sessions/{sid}"), 404)
    assert_error(http.post("/v1/sessions/no-such-session/replan", json={"scan": SCAN}), 404)
    assert_error(http.delete("/v1/sessions/no-such-session"), 404)
    assert http.post(f"/v1/sessions/{other_id}/replan", json={"scan": SCAN}).json()["seq"] == 2
    # the server runs with --session-ttl 3: an idle session expires and is then a 404
    time.sleep(3.5)
    assert_error(http.post(f"/v1/sessions/{other_id}/replan", json={"scan": SCAN}), 404)
    assert_error(http.delete(f"/v1/sessions/{other_id}"), 404)


# --- errors ---------------------------------------------------------------------------------------

POST_ROUTES = ("/v1/maps", "/v1/localize", "/v1/plan", "/v1/sessions", "/v1/sessions/x/replan")


def test_400_malformed(http):
    for route in POST_ROUTES:
        for content in (b'{"map_id": ', b"not json", b"{'a': 1}", b'{"a": 1,}', b"\xff\xfe"):
            assert_error(http.post(route, content=content, headers=JSON), 400)


def test_404_unknowns(http):
    assert_error(http.get("/v1/maps/0123"), 404)
    assert_error(http.delete("/v1/maps/0123"), 404)
    assert_error(http.post("/v1/plan", json={"map_id": "0123", "scan": SCAN, "goal": GOAL, **FAST}), 404)
    assert_error(http.post("/v1/sessions", json={"map_id": "0123", "scan": SCAN, "goal": GOAL, **FAST}), 404)
    assert_error(http.get("/v1/nothing"), 404)


def tiny_png(width: int, height: int) -> bytes:
    """A PNG whose header says width x height (its pixel data is a stub): read without decoding."""

    def chunk(kind: bytes, data: bytes) -> bytes:
        return struct.pack(">I", len(data)) + kind + data + struct.pack(">I", zlib.crc32(kind + data))

    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0"))
        + chunk(b"IEND", b"")
    )


def test_413_too_large(http, room_id):
    """Bodies over the limit (--max-body-mb 4) and maps over 4096 cells a side are 413."""
    big = b'{"map_id": "x", "scan": {"ranges": [' + b"1.0," * (1_200_000) + b"1.0]}}"
    assert_error(http.post("/v1/localize", content=big, headers=JSON), 413)
    for width, height in ((4097, 1), (1, 4097)):
        grid = {
            "width": width,
            "height": height,
            "resolution": 0.05,
            "origin": {"x": 0, "y": 0, "theta": 0},
            "data": [0] * (width * height),
        }
        assert_error(http.post("/v1/maps", json=grid), 413)
        assert_error(http.post("/v1/plan", json={"map": grid, "scan": SCAN, "goal": GOAL, **FAST}), 413)
        png = image_map(encode(np.zeros((height, width)), "PNG"))
        assert_error(http.post("/v1/maps", json=png), 413)
    for width, height in ((5000, 10), (100_000, 100_000)):  # headers only: no pixels are decoded
        assert_error(http.post("/v1/maps", json=image_map(tiny_png(width, height))), 413)
    edge = image_map(encode(np.full((1, 4096), 255), "PNG"))
    assert http.post("/v1/maps", json=edge).status_code == 201  # 4096 a side is accepted


NON_FINITE = (b"NaN", b"Infinity", b"-Infinity", b"1e999", b"-1e999")


def non_finite_bodies(room_id: str, literal: bytes):
    """(route, body) pairs with one non-finite literal somewhere, for every number of the contract."""
    scan = json.dumps(SCAN).encode()
    goal = json.dumps(GOAL).encode()
    grid = json.dumps(ROOM).encode()
    mid = room_id.encode()
    lit = literal
    yield "/v1/maps", grid.replace(b'"resolution": 0.1', b'"resolution": ' + lit)
    yield "/v1/maps", grid.replace(b'"x": -2.0', b'"x": ' + lit)
    yield "/v1/maps", grid.replace(b'"data": [100', b'"data": [' + lit)
    img = json.dumps(image_map(encode(np.zeros((2, 2)), "PNG"))).encode()
    yield "/v1/maps", img.replace(b'"origin": [0.0', b'"origin": [' + lit)
    yield "/v1/maps", img[:-1] + b', "occupied_thresh": ' + lit + b"}"
    yield "/v1/maps", img[:-1] + b', "negate": ' + lit + b"}"
    scans = (
        b'{"ranges": [1.0, ' + lit + b"]}",
        b'{"ranges": [1.0, 2.0], "angle_min": ' + lit + b"}",
        b'{"ranges": [1.0, 2.0], "angle_increment": ' + lit + b"}",
        b'{"ranges": [1.0, 2.0], "range_max": ' + lit + b"}",
    )
    for s in scans:
        yield "/v1/localize", b'{"map_id": "%s", "scan": %s}' % (mid, s)
        yield "/v1/plan", b'{"map_id": "%s", "scan": %s, "goal": %s}' % (mid, s, goal)
        yield "/v1/sessions/x/replan", b'{"scan": %s}' % s
    for g in (b'{"x": %s, "y": 0, "theta": 0}' % lit, b'{"x": 0, "y": 0, "theta": %s}' % lit):
        yield "/v1/plan", b'{"map_id": "%s", "scan": %s, "goal": %s}' % (mid, scan, g)
        yield "/v1/sessions", b'{"map_id": "%s", "scan": %s, "goal": %s}' % (mid, scan, g)
    yield "/v1/localize", b'{"map_id": "%s", "scan": %s, "num_samples": %s}' % (mid, scan, lit)
    yield "/v1/localize", b'{"map_id": "%s", "scan": %s, "seed": %s}' % (mid, scan, lit)
    yield "/v1/localize", b'{"map": %s, "scan": %s}' % (grid.replace(b'"y": -1.5', b'"y": ' + lit), scan)
    yield "/v1/sessions/x/replan", b'{"scan": %s, "odometry": {"dx": %s, "dy": 0, "dtheta": 0}}' % (scan, lit)
    yield "/v1/localize", b'{"map_id": "%s", "scan": %s, "extra": [%s]}' % (mid, scan, lit)


@pytest.mark.parametrize("literal", NON_FINITE)
def test_422_non_finite_anywhere(http, room_id, literal):
    """NaN or an infinity anywhere in a request is a 422 (even where a 404 would follow)."""
    for route, body in non_finite_bodies(room_id, literal):
        assert_error(http.post(route, content=body, headers=JSON), 422)


def test_422_wrong_shape_and_out_of_range(http, room_id):
    base = {"map_id": room_id, "scan": SCAN, "goal": GOAL, **FAST}
    plan_changes = (
        {"num_samples": 0},
        {"num_samples": 10**6},
        {"num_samples": 2.5},
        {"steps": 0},
        {"steps": 10**6},
        {"seed": -1},
        {"seed": 2**64},
        {"seed": "seven"},
        {"scan": {"ranges": []}},
        {"scan": {"ranges": "1, 2"}},
        {"scan": {"ranges": [1.0, -1.0] * 32}},
        {"scan": {"ranges": [1.0] * 64, "range_max": 0}},
        {"scan": {"ranges": [1.0] * 64, "range_max": -1}},
        {"scan": {"ranges": [1.0] * 64, "angle_increment": 0}},
        {"scan": [1.0] * 64},
        {"scan": None},
        {"goal": {"x": 1}},
        {"goal": [1, 2, 0]},
        {"goal": None},
        {"map_id": None},
        {"map": ROOM},  # both map_id and map
        {"model": 3},
        {"num_samples": True},  # a boolean is not a number
        {"goal": {"x": True, "y": 0.0, "theta": 0.0}},
        {"goal": {"x": "1.0", "y": 0.0, "theta": 0.0}},  # nor is a numeric string
        {"scan": {"ranges": ["1.0"] * 64}},
        {"return_candidates": "maybe", "return_samples": "maybe"},
    )
    for change in plan_changes:
        assert_error(http.post("/v1/plan", json={**base, **change}), 422)
        loc = {k: v for k, v in {**base, **change}.items() if k != "goal"}
        if "goal" not in change:
            assert_error(http.post("/v1/localize", json=loc), 422)
    for body in ([], [base], 3, "plan", {}):
        assert_error(http.post("/v1/plan", json=body), 422)
    # finite but absurd magnitudes are out of range (422), never a crash or a non-finite answer
    for change in (
        {"goal": {"x": 1e300, "y": 0.0, "theta": 0.0}},
        {"goal": {"x": -1.7e308, "y": 0.0, "theta": 0.0}},
        {"goal": {"x": 0.0, "y": 0.0, "theta": 1e300}},
        {"scan": {**SCAN, "angle_min": 1e308}},
        {"map_id": None, "map": {**ROOM, "resolution": 1e308}},
        {"map_id": None, "map": {**ROOM, "resolution": 1e-300}},
        {"map_id": None, "map": {**ROOM, "origin": {"x": 1.7e308, "y": 0.0, "theta": 0.0}}},
    ):
        assert_error(http.post("/v1/plan", json={**base, **change}), 422)
    session = http.post("/v1/sessions", json=base).json()["session_id"]
    odometry = {"dx": 1e308, "dy": -1e308, "dtheta": 1e308}
    assert_error(http.post(f"/v1/sessions/{session}/replan", json={"scan": SCAN, "odometry": odometry}), 422)
    assert http.post(f"/v1/sessions/{session}/replan", json={"scan": SCAN}).json()["seq"] == 1
    # a huge finite range is a ray that hit nothing inside the map, not a crash
    r = http.post("/v1/plan", json={**base, "scan": {"ranges": [1e308] * 64}})
    assert r.status_code == 200
    assert_plan(r.json())
    grid_changes = (
        {"data": ROOM["data"][:-1]},
        {"data": [101] + ROOM["data"][1:]},
        {"data": [-2] + ROOM["data"][1:]},
        {"data": [0.5] + ROOM["data"][1:]},
        {"data": "0" * 1200},
        {"width": 0, "data": []},
        {"width": -40},
        {"resolution": 0},
        {"resolution": -0.1},
        {"origin": {"x": 0, "y": 0, "theta": 0.5}},
        {"origin": [0, 0, 0]},
        {"width": 40.5},
        {"width": True, "height": True, "data": [0]},
        {"data": [False] * 1200},
    )
    for change in grid_changes:
        assert_error(http.post("/v1/maps", json={**ROOM, **change}), 422)
    png = image_map(encode(np.zeros((4, 4)), "PNG"))
    image_changes = (
        {"image_base64": "not base64!"},
        {"image_base64": base64.b64encode(b"hello, not an image").decode()},
        {"image_base64": base64.b64encode(encode(np.zeros((4, 4)), "PNG")[:40]).decode()},  # truncated
        {"origin": [0, 0]},
        {"origin": [0, 0, 1.0]},
        {"negate": 2},
        {"occupied_thresh": 1.5},
        {"free_thresh": 0.9, "occupied_thresh": 0.5},
        {"resolution": 0},
    )
    for change in image_changes:
        assert_error(http.post("/v1/maps", json={**png, **change}), 422)


def test_other_methods_and_content_types_keep_the_error_body(http):
    """Every error is the contract's error body, whatever the route or method."""
    assert "POST" in assert_error_response(http.put("/v1/maps"), 405).headers["Allow"]
    assert "POST" in assert_error_response(http.get("/v1/plan"), 405).headers["Allow"]
    r = http.post("/v1/plan", content=b"", headers=JSON)
    assert_error(r, 400)


def test_json_without_content_type(http, room_id):
    """A client that sends the JSON body without a Content-Type header is understood."""
    body = json.dumps({"map_id": room_id, "scan": SCAN, **FAST}).encode()
    r = http.post("/v1/localize", content=body)
    assert "content-type" not in r.request.headers
    assert r.status_code == 200, r.text
    assert_localize(r.json())


def test_bad_requests_leave_state_intact(http, room_id):
    """A bad request never changes another client's state and never loses a stored map."""
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "seed": 9, **FAST}
    before = http.post("/v1/plan", json=body).json()["path"]
    session = http.post("/v1/sessions", json=body).json()["session_id"]
    for bad in (b"{", b'{"map_id": "%s", "scan": {"ranges": [NaN]}}' % room_id.encode(), b"[]"):
        for route in POST_ROUTES:
            assert http.post(route, content=bad, headers=JSON).status_code in (400, 404, 422)
    assert_error(http.delete("/v1/maps/" + room_id[:-1]), 404)
    assert_error(http.post("/v1/maps", json={**ROOM, "data": []}), 422)
    assert http.get(f"/v1/maps/{room_id}").status_code == 200
    assert http.post("/v1/plan", json=body).json()["path"] == before
    r = http.post(f"/v1/sessions/{session}/replan", json={"scan": SCAN})
    assert r.status_code == 200 and r.json()["seq"] == 1
    assert http.delete(f"/v1/sessions/{session}").status_code == 204
    assert http.get("/healthz").status_code == 200


# --- gRPC -----------------------------------------------------------------------------------------


def test_grpc_status_codes(server, room_id):
    """The gRPC service answers the same errors with the matching status codes; health + reflection."""
    goal = pb.Pose(x=1.0, y=0.5, theta=0.3)
    scan = pb.Scan(ranges=SCAN["ranges"])
    with grpc.insecure_channel(server.grpc) as channel:
        stub = pb_grpc.NavigationStub(channel)

        def code_of(call, request):
            with pytest.raises(grpc.RpcError) as e:
                call(request, timeout=30)
            return e.value.code()

        ok = stub.Plan(pb.PlanRequest(map_id=room_id, scan=scan, goal=goal, num_samples=8, steps=2, seed=5))
        assert len(ok.path) >= 2 and ok.path[0] == ok.start
        rest_path = [pb.Pose(**p) for p in _rest_plan(server, room_id)]
        assert list(ok.path) == rest_path  # the same answer over both transports
        assert code_of(stub.GetMap, pb.MapId(map_id="0123")) == grpc.StatusCode.NOT_FOUND
        assert code_of(stub.DeleteMap, pb.MapId(map_id="0123")) == grpc.StatusCode.NOT_FOUND
        assert (
            code_of(stub.Plan, pb.PlanRequest(map_id="0123", scan=scan, goal=goal))
            == grpc.StatusCode.NOT_FOUND
        )
        unknown_model = pb.PlanRequest(map_id=room_id, scan=scan, goal=goal, model="nope@0")
        assert code_of(stub.Plan, unknown_model) == grpc.StatusCode.NOT_FOUND
        invalid = (
            pb.PlanRequest(map_id=room_id, scan=pb.Scan(ranges=[1.0, math.nan] * 32), goal=goal),
            pb.PlanRequest(map_id=room_id, scan=scan, goal=pb.Pose(x=math.inf, y=0)),
            pb.PlanRequest(map_id=room_id, scan=pb.Scan(ranges=[1.0] * 16, angle_increment=0.01), goal=goal),
            pb.PlanRequest(map_id=room_id, scan=scan, goal=goal, num_samples=0),
            pb.PlanRequest(scan=scan, goal=goal),
        )
        for request in invalid:
            assert code_of(stub.Plan, request) == grpc.StatusCode.INVALID_ARGUMENT
        loc = pb.LocalizeRequest(map_id=room_id, scan=pb.Scan(ranges=SCAN["ranges"], range_max=math.nan))
        assert code_of(stub.Localize, loc) == grpc.StatusCode.INVALID_ARGUMENT
        bad_grid = pb.Map(grid=pb.OccupancyGrid(width=2, height=2, resolution=0.1, data=[0, 0, 0]))
        assert code_of(stub.PutMap, bad_grid) == grpc.StatusCode.INVALID_ARGUMENT
        wide = pb.Map(grid=pb.OccupancyGrid(width=4097, height=1, resolution=0.1, data=[0] * 4097))
        assert code_of(stub.PutMap, wide) == grpc.StatusCode.RESOURCE_EXHAUSTED
        huge = pb.Map(
            map_server=pb.MapServerMap(image=tiny_png(100_000, 100_000), resolution=0.1, origin=[0, 0, 0])
        )
        assert code_of(stub.PutMap, huge) == grpc.StatusCode.RESOURCE_EXHAUSTED

        # Replan stream: open, one step per answer in order, seq 0, 1, 2
        open_msg = pb.ReplanRequest(
            open=pb.PlanRequest(map_id=room_id, scan=scan, goal=goal, num_samples=8, steps=2)
        )
        step = pb.ReplanRequest(step=pb.ReplanStep(scan=scan, odometry=pb.Odometry(dx=0.1, dy=0, dtheta=0)))
        answers = list(stub.Replan(iter([open_msg, step, step]), timeout=60))
        assert [a.seq for a in answers] == [0, 1, 2]
        assert len({a.session_id for a in answers}) == 1 and answers[0].session_id
        with pytest.raises(grpc.RpcError) as e:
            list(stub.Replan(iter([step]), timeout=30))
        assert e.value.code() == grpc.StatusCode.INVALID_ARGUMENT

        health = health_pb2_grpc.HealthStub(channel).Check(
            health_pb2.HealthCheckRequest(service=""), timeout=10
        )
        assert health.status == health_pb2.HealthCheckResponse.SERVING
        from grpc_reflection.v1alpha import reflection_pb2, reflection_pb2_grpc

        reflection = reflection_pb2_grpc.ServerReflectionStub(channel)
        replies = reflection.ServerReflectionInfo(
            iter([reflection_pb2.ServerReflectionRequest(list_services="")])
        )
        names = {s.name for reply in replies for s in reply.list_services_response.service}
        assert {"diffnav.v1.Navigation", "grpc.health.v1.Health"} <= names
    assert http_ok(server)


def _rest_plan(server, room_id) -> list[dict]:
    import httpx

    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, "num_samples": 8, "steps": 2, "seed": 5}
    return httpx.post(server.url + "/v1/plan", json=body, timeout=30).json()["path"]


def http_ok(server) -> bool:
    import httpx

    return httpx.get(server.url + "/healthz", timeout=10).status_code == 200


# --- last: restart ----------------------------------------------------------------------------------


def test_session_cap_is_429_with_retry_after(http, room_id):
    """Overloaded (here: --max-sessions 8) is a 429 with Retry-After, and closing frees a slot."""
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, **FAST}
    opened, refused = [], None
    try:
        for _ in range(9):
            r = http.post("/v1/sessions", json=body)
            if r.status_code != 201:
                refused = r
                break
            opened.append(r.json()["session_id"])
        assert refused is not None and len(opened) <= 8
        assert_error(refused, 429)
        assert int(refused.headers["Retry-After"]) >= 1
    finally:
        for sid in opened:
            http.delete(f"/v1/sessions/{sid}")
    r = http.post("/v1/sessions", json=body)
    assert r.status_code == 201
    assert http.delete(f"/v1/sessions/{r.json()['session_id']}").status_code == 204


def test_default_ports_and_host():
    """Default ports: HTTP 8000, gRPC 50051, both on 127.0.0.1 (as `diffnav serve --help` says)."""
    import re
    import subprocess
    import sys

    out = subprocess.run(
        [sys.executable, "-m", "diffnav_server.cli", "--help"],
        capture_output=True,
        text=True,
        timeout=60,
        env={"COLUMNS": "200", "PATH": "/usr/bin:/bin", "NO_COLOR": "1"},
    ).stdout
    out = re.sub(r"\x1b\[[0-9;]*m", "", out)
    assert re.search(r"--host\b.*\[default: 127\.0\.0\.1\]", out), out
    assert re.search(r"--http-port\b.*\[default: 8000\]", out), out
    assert re.search(r"--grpc-port\b.*\[default: 50051\]", out), out


def test_not_ready_is_503(server, tmp_path):
    """Before a model is loaded: /healthz 200, /readyz 503, every call 503 with Retry-After;
    gRPC: health NOT_SERVING and UNAVAILABLE."""
    import httpx

    server.stop()
    (tmp_path / "no-models").mkdir()
    bare = ServerProcess(tmp_path / "no-models", tmp_path / "data").start(wait_ready=False)
    try:
        assert httpx.get(bare.url + "/healthz", timeout=10).status_code == 200
        r = httpx.get(bare.url + "/readyz", timeout=10)
        assert_error(r, 503)
        body = {"map": ROOM, "scan": SCAN, **FAST}
        r = httpx.post(bare.url + "/v1/localize", json=body, timeout=10)
        assert_error(r, 503)
        assert int(r.headers["Retry-After"]) >= 1
        with grpc.insecure_channel(bare.grpc) as channel:
            health = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest(), timeout=10)
            assert health.status == health_pb2.HealthCheckResponse.NOT_SERVING
            with pytest.raises(grpc.RpcError) as e:
                pb_grpc.NavigationStub(channel).ListModels(pb.Empty(), timeout=10)
            assert e.value.code() == grpc.StatusCode.UNAVAILABLE
    finally:
        bare.stop()


def test_maps_survive_restart(server, room_id):
    """Maps survive a server restart (same data dir, new process). Runs last: it moves the server."""
    import httpx

    if server.process.poll() is None:
        server.stop()
    server.start()
    r = httpx.get(f"{server.url}/v1/maps/{room_id}", timeout=30)
    assert r.status_code == 200 and r.json()["map_id"] == room_id
    body = {"map_id": room_id, "scan": SCAN, "goal": GOAL, **FAST}
    assert httpx.post(server.url + "/v1/plan", json=body, timeout=30).status_code == 200
