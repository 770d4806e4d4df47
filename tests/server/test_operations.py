"""Operations: metrics, session expiry, restart, not-ready, shutdown, the async SDK and diffnav-load."""

import asyncio
import json
import threading
import time

import grpc
import httpx
import pytest
from diffnav_client import AsyncDiffnavClient, DiffnavClient, DiffnavError
from diffnav_client.load import main as load_main
from diffnav_client.load import synthetic_scenario
from grpc_health.v1 import health_pb2, health_pb2_grpc

from .conftest import ServerProcess

SCENE = synthetic_scenario()


@pytest.fixture(scope="module")
def map_id(rest):
    return rest.put_map(SCENE["map"]).map_id


def metric_values(text: str, name: str) -> dict[str, float]:
    """{labels: value} of one metric in the Prometheus text format."""
    values = {}
    for line in text.splitlines():
        if line.startswith(name) and not line.startswith("#"):
            key, value = line.rsplit(" ", 1)
            values[key[len(name) :]] = float(value)
    return values


def test_metrics_count_both_transports_and_engine(server, rest, grpc_client, map_id):
    before = httpx.get(server.url + "/metrics").text
    rest.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1)
    grpc_client.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1)
    response = httpx.get(server.url + "/metrics")
    assert response.status_code == 200 and response.headers["content-type"].startswith("text/plain")
    after = response.text
    rest_key = '{endpoint="POST /v1/plan",status="200",transport="rest"}'
    grpc_key = '{endpoint="Plan",status="OK",transport="grpc"}'
    old = metric_values(before, "diffnav_requests_total")
    new = metric_values(after, "diffnav_requests_total")
    assert new[rest_key] == old.get(rest_key, 0) + 1 and new[grpc_key] == old.get(grpc_key, 0) + 1
    assert (
        metric_values(after, "diffnav_request_duration_seconds_count")['{endpoint="Plan",transport="grpc"}']
        >= 1
    )
    assert (
        metric_values(after, "diffnav_engine_requests_plan")[""]
        >= metric_values(before, "diffnav_engine_requests_plan")[""] + 2
    )
    for name in ("diffnav_engine_sessions_open", "diffnav_engine_map_cache_hits", "diffnav_engine_models"):
        assert name in after


def test_session_expires_after_its_ttl(server, rest, map_id):
    """The shared server runs with --session-ttl 3."""
    session = rest.replan_session(map_id, SCENE["goal"], SCENE["scan"], num_samples=4, steps=1)
    assert session.replan(SCENE["scan"]).seq == 1
    time.sleep(3.5)
    with pytest.raises(DiffnavError) as e:
        session.replan(SCENE["scan"])
    assert e.value.status == 404


def test_async_client_matches_the_blocking_one(server, rest, map_id):
    expected = rest.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1, seed=9).path

    async def run(url, transport):
        async with AsyncDiffnavClient(url, transport=transport) as client:
            assert await client.ready()
            assert (await client.put_map(SCENE["map"])).map_id == map_id
            plan = await client.plan(map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1, seed=9)
            async with client.replan_session(
                map_id, SCENE["goal"], SCENE["scan"], num_samples=4, steps=1
            ) as s:
                seqs = [(await s.replan(SCENE["scan"])).seq for _ in range(2)]
            with pytest.raises(DiffnavError) as e:
                await client.get_map("0000")
            return plan.path, seqs, e.value.status

    for url, transport in ((server.url, "rest"), (server.grpc, "grpc")):
        assert asyncio.run(run(url, transport)) == (expected, [1, 2], 404)


@pytest.mark.parametrize(
    "transport,op,selection",
    [("rest", "plan", "scan"), ("grpc", "replan", "kde"), ("grpc", "localize", "scan")],
)
def test_load_tester_closed_loop(server, capsys, transport, op, selection):
    code = load_main(
        [
            "--url",
            server.url,
            "--grpc-url",
            server.grpc,
            "--transport",
            transport,
            "--op",
            op,
            "--concurrency",
            "1,3",
            "--requests",
            "6",
            "--num-samples",
            "4",
            "--steps",
            "1",
            "--warmup",
            "1",
            "--selection",
            selection,
            "--json",
        ]
    )
    results = json.loads(capsys.readouterr().out)
    assert code == 0 and [r["concurrency"] for r in results] == [1, 3]
    for r in results:
        assert r["requests"] == 6 and r["errors"] == {} and r["throughput"] > 0
        lat = r["latency_ms"]
        assert 0 < lat["p50"] <= lat["p90"] <= lat["p95"] <= lat["p99"] <= lat["max"]
        assert 0 < r["confidence_mean"] <= 1 and 1 <= r["modes_mean"] <= 8
        if op == "replan":  # counted from the answers' own flags
            assert 0 <= r["arrivals"] <= 6 and 0 <= r["relocalizations"] <= 6
            assert r["relocalizations"] == round(6 * (1 - r["warm_start_fraction"]))


def test_load_tester_open_loop_and_errors(server, capsys):
    code = load_main(
        [
            "--url",
            server.url,
            "--op",
            "plan",
            "--rate",
            "20",
            "--requests",
            "8",
            "--num-samples",
            "100000",
            "--warmup",
            "0",
            "--json",
        ]
    )
    (result,) = json.loads(capsys.readouterr().out)
    assert code == 1 and result["rate"] == 20 and result["requests"] == 8
    assert result["errors"] == {"422 invalid": 8}  # every request refused, counted, not crashed


def test_load_tester_stays_on_loopback():
    with pytest.raises(SystemExit):
        load_main(["--url", "http://10.1.2.3:8000", "--requests", "1"])


def test_restart_keeps_maps_and_shutdown_is_graceful(tiny_models_dir, tmp_path):
    proc = ServerProcess(tiny_models_dir, tmp_path / "data", ("--grace", "60")).start()
    with DiffnavClient(proc.url, timeout=120) as client:
        info = client.put_map(SCENE["map"])
        slow = {}

        def in_flight():
            slow["answer"] = client.plan(
                info.map_id, SCENE["scan"], SCENE["goal"], num_samples=1024, steps=15
            )

        worker = threading.Thread(target=in_flight)
        worker.start()
        time.sleep(0.3)  # the plan is running when SIGTERM arrives
        assert proc.stop() == 0
        worker.join()
    assert len(slow["answer"].path) == 32  # it finished before the server went away
    assert slow["answer"].timing_ms["total"] > 300  # and was still running when SIGTERM came
    proc.start()
    try:
        with DiffnavClient(proc.url) as client:
            assert client.get_map(info.map_id) == info
            assert (
                len(client.plan(info.map_id, SCENE["scan"], SCENE["goal"], num_samples=4, steps=1).path) == 32
            )
    finally:
        proc.stop()


def test_not_ready_is_503(tmp_path):
    (tmp_path / "no-models").mkdir()
    proc = ServerProcess(tmp_path / "no-models", tmp_path / "data").start(wait_ready=False)
    try:
        r = httpx.get(proc.url + "/readyz")
        assert (
            r.status_code == 503 and r.json()["error"]["code"] == "unavailable" and r.headers["Retry-After"]
        )
        r = httpx.post(
            proc.url + "/v1/plan", json={"map_id": "x", "scan": SCENE["scan"], "goal": SCENE["goal"]}
        )
        assert r.status_code == 503 and int(r.headers["Retry-After"]) >= 1
        with DiffnavClient(proc.grpc, transport="grpc") as client:
            assert not client.ready()
            with pytest.raises(DiffnavError) as e:
                client.models()
            assert (e.value.grpc_status, e.value.status) == ("UNAVAILABLE", 503)
        with grpc.insecure_channel(proc.grpc) as channel:
            status = health_pb2_grpc.HealthStub(channel).Check(health_pb2.HealthCheckRequest()).status
        assert status == health_pb2.HealthCheckResponse.NOT_SERVING
    finally:
        proc.stop()
