"""`diffnav serve --replicas 2` on a local Ray: the contract's endpoints through the replicas, map
affinity, answers equal to one process's, a replica killed (`kill -9`) under open sessions on both
transports, and a clean shutdown."""

import math
import os
import signal
import time

import grpc
import httpx
import pytest
from cluster.helpers import Server, alive, descendants, scene, wait_for
from diffnav_client import DiffnavClient, Odometry

SCENE = scene(0)


def session_body(map_id: str, seed: int = 0) -> dict:
    return {
        "map_id": map_id,
        "scan": SCENE["scan"],
        "goal": SCENE["goal"],
        "num_samples": 8,
        "steps": 2,
        "seed": seed,
    }


def replan_body() -> dict:
    return {"scan": SCENE["scan"], "odometry": {"dx": 0.01, "dy": 0.0, "dtheta": 0.0}}


def replicas(url: str) -> list[dict]:
    response = httpx.get(url + "/v1/cluster", timeout=10)
    assert response.status_code == 200, response.text
    return response.json()["replicas"]


@pytest.fixture(scope="module")
def map_id(cluster):
    response = httpx.post(cluster.url + "/v1/maps", json=SCENE["map"], timeout=30)
    assert response.status_code == 201, response.text
    return response.json()["map_id"]


def test_the_contract_through_two_replicas(cluster, map_id):
    url = cluster.url
    assert httpx.post(url + "/v1/maps", json=SCENE["map"], timeout=30).json()["map_id"] == map_id  # same id
    assert httpx.get(f"{url}/v1/maps/{map_id}").json()["width"] == SCENE["map"]["width"]
    assert {m["name"] for m in httpx.get(url + "/v1/models").json()["models"]} == {"joint", "localizer"}
    body = {"map_id": map_id, "scan": SCENE["scan"], "num_samples": 8, "steps": 2, "seed": 5}
    first, again = (httpx.post(url + "/v1/localize", json=body, timeout=30) for _ in range(2))
    assert first.status_code == 200 and first.json()["pose"] == again.json()["pose"]  # seeded: the same
    plan = httpx.post(url + "/v1/plan", json={**session_body(map_id), "seed": 1}, timeout=30)
    assert plan.status_code == 200 and len(plan.json()["path"]) > 1
    opened = httpx.post(url + "/v1/sessions", json=session_body(map_id), timeout=30)
    assert opened.status_code == 201, opened.text
    sid = opened.json()["session_id"]
    for seq in (1, 2, 3):
        step = httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body(), timeout=30)
        assert step.status_code == 200 and step.json()["seq"] == seq, step.text
    # bad input is a 4xx through the replicas too, and leaves the session as it was
    bad = httpx.post(f"{url}/v1/sessions/{sid}/replan", json={"scan": {"ranges": [1.0] * 7}}, timeout=30)
    assert bad.status_code == 422, bad.text
    assert httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body(), timeout=30).json()["seq"] == 4
    nan = httpx.post(url + "/v1/localize", content=b'{"map_id": "x", "scan": {"ranges": [NaN]}}')
    assert nan.status_code == 422
    assert httpx.post(url + "/v1/localize", json={**body, "map_id": "0" * 64}).status_code == 404
    assert httpx.delete(f"{url}/v1/sessions/{sid}").status_code == 204
    assert httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body()).status_code == 404
    listed = replicas(url)
    assert len(listed) == 2 and len({r["pid"] for r in listed}) == 2
    assert all(r["node"] and r["maps_cached"] >= 0 and r["sessions"] >= 0 for r in listed)
    assert os.getpid() not in {r["pid"] for r in listed}


def test_a_map_stays_on_the_replicas_that_encoded_it(cluster):
    """Map affinity: 8 maps, 6 localizes each; the map's requests find its encoding cached."""
    url = cluster.url
    ids = [
        httpx.post(url + "/v1/maps", json=scene(k)["map"], timeout=30).json()["map_id"] for k in range(1, 9)
    ]
    before = httpx.get(url + "/metrics").text
    for _ in range(6):
        for k, mid in enumerate(ids, start=1):
            body = {"map_id": mid, "scan": scene(k)["scan"], "num_samples": 4, "steps": 1}
            assert httpx.post(url + "/v1/localize", json=body, timeout=30).status_code == 200
    after = httpx.get(url + "/metrics").text
    hits = metric(after, "map_cache_hits") - metric(before, "map_cache_hits")
    misses = metric(after, "map_cache_misses") - metric(before, "map_cache_misses")
    assert hits / (hits + misses) >= 0.75, (hits, misses)  # 8 of 48 at most are first encodings
    listed = wait_for(lambda: replicas(url))
    assert sum(r["maps_cached"] for r in listed) >= 8


def metric(text: str, name: str) -> float:
    for line in text.splitlines():
        if line.startswith(f"diffnav_engine_{name} "):
            return float(line.split()[1])
    raise KeyError(name)


def test_answers_through_the_replicas_equal_one_process(cluster, single):
    """The same seeded localize, plan and session (with its replans) on one process and through the
    replicas: the same answers (the session's state, noise stream included, travels between them)."""
    answers = []
    for server in (single, cluster):
        with DiffnavClient(server.url) as client:
            mid = client.put_map(SCENE["map"]).map_id
            loc = client.localize(mid, SCENE["scan"], num_samples=8, steps=2, seed=3)
            plan = client.plan(mid, SCENE["scan"], SCENE["goal"], num_samples=8, steps=2, seed=4)
        with (
            DiffnavClient(server.grpc, transport="grpc") as client,
            client.replan_session(mid, SCENE["goal"], SCENE["scan"], num_samples=8, steps=2, seed=6) as s,
        ):
            steps = [s.replan(SCENE["scan"], Odometry(0.01 * k, 0.0, 0.0)) for k in range(4)]
        answers.append((loc.pose, plan.path, [step.path for step in steps], [step.seq for step in steps]))
    (loc1, plan1, steps1, seq1), (loc2, plan2, steps2, seq2) = answers
    assert seq1 == seq2 == [1, 2, 3, 4]
    close(loc1, loc2)
    for a, b in zip([plan1, *steps1], [plan2, *steps2], strict=True):
        assert len(a) == len(b)
        for p, q in zip(a, b, strict=True):
            close(p, q)


def close(p, q, tol: float = 1e-4) -> None:
    assert math.hypot(p.x - q.x, p.y - q.y) <= tol and abs(p.theta - q.theta) <= tol, (p, q)


def test_a_replica_killed_under_sessions_costs_no_session(cluster, map_id):
    """kill -9 of the replica that served a REST session and a gRPC Replan stream: both go on
    (200 / the next message answered, seq continuing), and Serve replaces the replica."""
    url = cluster.url
    sid = httpx.post(url + "/v1/sessions", json=session_body(map_id, 1), timeout=30).json()["session_id"]
    assert httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body(), timeout=30).json()["seq"] == 1
    with (
        DiffnavClient(cluster.grpc, transport="grpc") as client,
        client.replan_session(map_id, SCENE["goal"], SCENE["scan"], num_samples=8, steps=2, seed=2) as s,
    ):
        assert s.replan(SCENE["scan"]).seq == 1
        victim = wait_for(lambda: [r for r in replicas(url) if r["sessions"] > 0])[0]
        os.kill(victim["pid"], signal.SIGKILL)
        step = httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body(), timeout=60)
        assert step.status_code == 200, step.text  # the slow one: a retry, maybe a map to encode
        assert step.json()["seq"] == 2
        assert s.replan(SCENE["scan"]).seq == 2  # the stream lives on
        t0 = time.monotonic()
        step = httpx.post(f"{url}/v1/sessions/{sid}/replan", json=replan_body(), timeout=30)
        assert step.json()["seq"] == 3 and s.replan(SCENE["scan"]).seq == 3
        assert time.monotonic() - t0 < 2.0  # only one replan was slow
    replaced = wait_for(
        lambda: len(r := replicas(url)) == 2 and victim["pid"] not in {x["pid"] for x in r}, timeout=60
    )
    assert replaced


def test_sigterm_stops_every_process_it_started(tiny_models_dir, tmp_path):
    server = Server(tiny_models_dir, tmp_path / "data", ("--replicas", "1")).start()
    started = descendants(server.process.pid)
    assert len(started) >= 3  # Ray's GCS, raylet, the replica (and Serve's controller, agents)
    mid = httpx.post(server.url + "/v1/maps", json=SCENE["map"], timeout=30).json()["map_id"]
    assert httpx.post(server.url + "/v1/sessions", json=session_body(mid), timeout=30).status_code == 201
    assert server.stop(signal.SIGTERM) == 0
    assert wait_for(lambda: not [pid for pid in started if alive(pid)], timeout=30), [
        pid for pid in started if alive(pid)
    ]


def test_grpc_lists_the_replicas_as_rest_does(cluster, single):
    from diffnav_client.proto import diffnav_pb2 as pb
    from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc

    for server, count in ((cluster, 2), (single, 1)):
        with grpc.insecure_channel(server.grpc) as channel:
            listed = pb_grpc.NavigationStub(channel).ListReplicas(pb.Empty(), timeout=30).replicas
        rest = replicas(server.url)
        assert len(listed) == len(rest) == count
        assert {(r.id, r.pid, r.node) for r in listed} == {(r["id"], r["pid"], r["node"]) for r in rest}
    assert replicas(single.url)[0]["pid"] == single.process.pid  # one process: the server itself
