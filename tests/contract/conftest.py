"""One real server for the contract tests, started with tests/server's `ServerProcess` on the tiny
models of tests/conftest.py. Module-scoped, so it is stopped before tests/server starts its own.
"""

import httpx
import pytest

from tests.server.conftest import LIMITS, ServerProcess


@pytest.fixture(scope="module")
def server(tiny_models_dir, tmp_path_factory):
    """Short session TTL, a small session cap and a 4 MiB body limit, to reach expiry, 429 and 413."""
    data_dir = tmp_path_factory.mktemp("contract") / "data"
    proc = ServerProcess(tiny_models_dir, data_dir, LIMITS).start()
    yield proc
    proc.stop()


@pytest.fixture
def http(server):
    """A raw HTTP client on the server of the moment (the restart test moves it to new ports)."""
    with httpx.Client(base_url=server.url, timeout=30.0) as client:
        yield client
