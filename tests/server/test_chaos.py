"""Chaos, short: kill -9 while maps are written and while sessions replan, then restart: every map
the server acknowledged is there and none is torn; sessions (held in memory) are gone, a 404 as
the contract says for an unknown session. A full data directory is a 507 with the error body and
leaves no partial map, in-process (a writer that fails with ENOSPC half-way) and, where this
process may mount one, on a real tmpfs that fills up."""

import base64
import errno
import io
import os
import subprocess
import threading
import time

import grpc
import httpx
import numpy as np
import pytest
from diffnav_client import DiffnavClient, DiffnavError
from diffnav_client.load import synthetic_scenario
from diffnav_client.maps import occupancy_grid
from diffnav_server.engine import map_store
from diffnav_server.engine.errors import StorageFullError
from diffnav_server.grpc_service import error_status

from .conftest import ServerProcess

SCENE = synthetic_scenario()
SMALL = {"num_samples": 4, "steps": 1, "seed": 0}
REAL_FDOPEN = os.fdopen


def random_grid_map(rng, size: int = 48) -> dict:
    """A distinct OccupancyGrid map (its id is its content hash)."""
    return occupancy_grid(rng.random((size, size)) < 0.2, 0.05)


def engine_stat(url: str, name: str) -> float:
    for line in httpx.get(url + "/metrics", timeout=10).text.splitlines():
        if line.startswith(f"diffnav_engine_{name} "):
            return float(line.split()[1])
    raise KeyError(name)


def kill9(proc: ServerProcess) -> None:
    proc.process.kill()  # SIGKILL: no shutdown, no flush
    proc.process.wait(10)


def test_kill_9_during_map_writes_loses_no_acknowledged_map(tiny_models_dir, tmp_path):
    data_dir = tmp_path / "data"
    proc = ServerProcess(tiny_models_dir, data_dir).start()
    acknowledged: dict[str, dict] = {}
    stop = threading.Event()

    def writer(seed: int):
        rng = np.random.default_rng(seed)
        with httpx.Client(base_url=proc.url, timeout=10) as http:
            while not stop.is_set():
                body = random_grid_map(rng)
                try:
                    r = http.post("/v1/maps", json=body)
                except httpx.TransportError:
                    return  # the server is gone
                if r.status_code == 201:
                    acknowledged[r.json()["map_id"]] = r.json()

    threads = [threading.Thread(target=writer, args=(seed,)) for seed in range(3)]
    for t in threads:
        t.start()
    end = time.monotonic() + 30
    while len(acknowledged) < 40 and time.monotonic() < end:
        time.sleep(0.02)
    kill9(proc)  # with three writers mid-request
    stop.set()
    for t in threads:
        t.join(10)
    assert len(acknowledged) >= 40

    restarted = ServerProcess(tiny_models_dir, data_dir).start()
    try:
        with httpx.Client(base_url=restarted.url, timeout=10) as http:
            for map_id, info in acknowledged.items():
                r = http.get(f"/v1/maps/{map_id}")
                assert r.status_code == 200, map_id
                assert r.json() == info
        assert engine_stat(restarted.url, "maps_ignored") == 0  # no torn or altered file
        assert not list((data_dir / "maps").glob(".*.tmp"))  # cut-short writes swept away
        assert engine_stat(restarted.url, "maps_stored") >= len(acknowledged)
        with DiffnavClient(restarted.url) as rest:  # and the maps still plan
            rest.plan(next(iter(acknowledged)), SCENE["scan"], SCENE["goal"], **SMALL)
    finally:
        restarted.stop()


def test_kill_9_during_sessions_then_restart(tiny_models_dir, tmp_path):
    data_dir = tmp_path / "data"
    proc = ServerProcess(tiny_models_dir, data_dir).start()
    rest = DiffnavClient(proc.url)
    grpc_client = DiffnavClient(proc.grpc, transport="grpc")
    map_id = rest.put_map(SCENE["map"]).map_id
    sessions = [rest.replan_session(map_id, SCENE["goal"], SCENE["scan"], **SMALL) for _ in range(3)]
    stream = grpc_client.replan_session(map_id, SCENE["goal"], SCENE["scan"], **SMALL)
    failures: list[Exception] = []
    stop = threading.Event()

    def replanner(session):
        while not stop.is_set():
            try:
                session.replan(SCENE["scan"], {"dx": 0.0, "dy": 0.0, "dtheta": 0.0})
            except (DiffnavError, httpx.TransportError) as e:
                failures.append(e)
                return

    threads = [threading.Thread(target=replanner, args=(s,)) for s in [*sessions, stream]]
    for t in threads:
        t.start()
    time.sleep(1.0)
    kill9(proc)
    for t in threads:
        t.join(15)
    stop.set()
    assert len(failures) == len(threads)  # every robot saw the server go, none hung
    stream_error = next(e for e in failures if isinstance(e, DiffnavError) and e.grpc_status)
    assert stream_error.grpc_status == "UNAVAILABLE"

    restarted = ServerProcess(tiny_models_dir, data_dir).start()
    try:
        with DiffnavClient(restarted.url) as rest2, DiffnavClient(restarted.grpc, transport="grpc") as grpc2:
            for session in sessions:  # sessions live in memory: unknown after a restart
                r = httpx.post(
                    f"{restarted.url}/v1/sessions/{session.session_id}/replan",
                    json={"scan": SCENE["scan"]},
                    timeout=10,
                )
                assert r.status_code == 404 and r.json()["error"]["code"] == "not_found"
            assert rest2.get_map(map_id).map_id == map_id  # the map survived
            with rest2.replan_session(map_id, SCENE["goal"], SCENE["scan"], **SMALL) as fresh:
                assert fresh.replan(SCENE["scan"]).seq == 1
            with grpc2.replan_session(map_id, SCENE["goal"], SCENE["scan"], **SMALL) as fresh:
                assert fresh.replan(SCENE["scan"]).seq == 1
    finally:
        restarted.stop()
        rest.close()
        grpc_client.close()


class HalfWritten:
    """A file whose disk fills up half-way through the write, as ENOSPC does."""

    def __init__(self, fd: int, mode: str):
        self._file = REAL_FDOPEN(fd, mode)

    def write(self, data: bytes) -> int:
        self._file.write(data[: len(data) // 2])
        self._file.flush()
        raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

    def __enter__(self):
        return self

    def __exit__(self, *exc):
        self._file.close()


def test_a_full_disk_is_a_507_and_leaves_no_partial_map(tiny_models_dir, tmp_path, monkeypatch):
    from diffnav_server.engine import Engine
    from diffnav_server.metrics import Metrics
    from diffnav_server.rest import create_app
    from diffnav_server.service import Limits, Service
    from fastapi.testclient import TestClient

    data_dir = tmp_path / "data"
    service = Service(lambda: Engine.from_dirs(tiny_models_dir, data_dir), Limits())
    service.start()
    assert service.wait_loaded(60)
    rng = np.random.default_rng(0)
    first, second = random_grid_map(rng), random_grid_map(rng)
    try:
        with TestClient(create_app(service, Metrics(service.stats))) as http:
            kept = http.post("/v1/maps", json=first).json()["map_id"]
            with monkeypatch.context() as patched:
                patched.setattr(map_store.os, "fdopen", HalfWritten)
                refused = http.post("/v1/maps", json=second)
            assert refused.status_code == 507
            assert refused.json()["error"]["code"] == "insufficient_storage"
            assert "no room" in refused.json()["error"]["message"]
            assert sorted(p.name for p in (data_dir / "maps").iterdir()) == [f"{kept}.map"]  # no .tmp left
            assert http.get(f"/v1/maps/{kept}").status_code == 200
            retried = http.post("/v1/maps", json=second)  # room again: the same map stores
            assert retried.status_code == 201
    finally:
        service.close()
    reopened = map_store.MapStore(data_dir)
    assert len(reopened) == 2 and reopened.ignored == {}


def test_a_full_disk_over_grpc_is_resource_exhausted():
    status, code, message = error_status(StorageFullError("the data directory has no room"))
    assert (status, code) == (grpc.StatusCode.RESOURCE_EXHAUSTED, "insufficient_storage")


def big_png_map(rng, side: int = 1024) -> dict:
    """A map_server map of random cells: ~1 bit per cell on disk, so a few fill a small tmpfs."""
    from PIL import Image

    pixels = np.where(rng.random((side, side)) < 0.5, 0, 254).astype(np.uint8)
    buf = io.BytesIO()
    Image.fromarray(pixels).save(buf, format="PNG")
    return {
        "image_base64": base64.b64encode(buf.getvalue()).decode(),
        "resolution": 0.05,
        "origin": [0, 0, 0],
    }


@pytest.fixture
def tiny_disk(tmp_path):
    """A 384 KiB tmpfs, where this process may mount one (root in a container that allows it)."""
    mount_point = tmp_path / "disk"
    mount_point.mkdir()
    done = subprocess.run(
        ["mount", "-t", "tmpfs", "-o", "size=384k", "tmpfs", str(mount_point)], capture_output=True
    )
    if done.returncode != 0:
        pytest.skip(f"cannot mount a tmpfs here: {done.stderr.decode().strip()}")
    yield mount_point
    subprocess.run(["umount", "-l", str(mount_point)], check=True)


def test_a_real_full_disk_on_both_transports(tiny_models_dir, tiny_disk):
    data_dir = tiny_disk / "data"
    proc = ServerProcess(tiny_models_dir, data_dir).start()
    rng = np.random.default_rng(1)
    acknowledged, refusals = [], []
    try:
        with DiffnavClient(proc.url) as rest, DiffnavClient(proc.grpc, transport="grpc") as over_grpc:
            for k in range(8):
                try:
                    acknowledged.append((rest if k % 2 else over_grpc).put_map(big_png_map(rng)).map_id)
                except DiffnavError as e:
                    refusals.append(e)
            assert acknowledged and len(refusals) >= 2, (acknowledged, refusals)
            assert {(e.status, e.code) for e in refusals} == {(507, "insufficient_storage")}
            assert {e.grpc_status for e in refusals} >= {None, "RESOURCE_EXHAUSTED"}  # both transports
            assert not list((data_dir / "maps").glob("*.tmp"))
            plan = rest.plan(acknowledged[0], SCENE["scan"], SCENE["goal"], **SMALL)  # still serving
            assert plan.path
    finally:
        proc.stop()
    restarted = ServerProcess(tiny_models_dir, data_dir).start()
    try:
        with DiffnavClient(restarted.url) as rest:
            assert [rest.get_map(m).map_id for m in acknowledged] == acknowledged
        assert engine_stat(restarted.url, "maps_ignored") == 0
    finally:
        restarted.stop()
