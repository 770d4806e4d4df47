"""`diffnav serve --replicas 2` as a real process (a local Ray instance it starts and stops), beside a
plain `diffnav serve` on the same models, so answers can be compared on the same scenes."""

import pytest
from cluster.helpers import Server


@pytest.fixture(scope="package")
def cluster(tiny_models_dir, tmp_path_factory):
    """`diffnav serve --replicas 2`: the replicas share one data directory."""
    data_dir = tmp_path_factory.mktemp("cluster") / "data"
    server = Server(tiny_models_dir, data_dir, ("--replicas", "2", "--session-ttl", "60")).start()
    yield server
    server.stop()


@pytest.fixture(scope="package")
def single(tiny_models_dir, tmp_path_factory):
    """A plain `diffnav serve` (one process, no Ray) on the same models."""
    data_dir = tmp_path_factory.mktemp("single") / "data"
    server = Server(tiny_models_dir, data_dir).start()
    yield server
    server.stop()
