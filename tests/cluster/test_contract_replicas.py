"""The whole contract suite (tests/contract/test_contract.py) once more, against
`diffnav serve --replicas 2`: every endpoint, error and session rule through the Ray Serve
replicas, with the limits the contract tests need (session expiry, 429, 413)."""

import httpx
import pytest

from tests.contract.test_contract import *  # noqa: F403 (the contract's tests and fixtures, collected here)
from tests.server.conftest import LIMITS, ServerProcess


@pytest.fixture(scope="module")
def server(tiny_models_dir, tmp_path_factory):
    data_dir = tmp_path_factory.mktemp("contract-replicas") / "data"
    proc = ServerProcess(tiny_models_dir, data_dir, (*LIMITS, "--replicas", "2")).start()
    yield proc
    proc.stop()


@pytest.fixture
def http(server):
    with httpx.Client(base_url=server.url, timeout=30.0) as client:
        yield client


def test_the_suite_runs_on_replicas(http):
    assert len(http.get("/v1/cluster").json()["replicas"]) == 2
