"""A real `diffnav serve` process on free loopback ports (tiny exported models, a tmp data dir)."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import httpx
import pytest
from ports import free_ports


@dataclass
class ServerProcess:
    """One server subprocess; `url` is REST, `grpc` is host:port."""

    models_dir: Path
    data_dir: Path
    args: tuple[str, ...] = ()
    process: subprocess.Popen | None = None

    def start(self, wait_ready: bool = True) -> "ServerProcess":
        self.http_port, self.grpc_port = free_ports(2)
        self.url = f"http://127.0.0.1:{self.http_port}"
        self.grpc = f"127.0.0.1:{self.grpc_port}"
        self.log = self.data_dir.parent / f"server-{self.http_port}.log"
        cmd = [
            sys.executable,
            "-m",
            "diffnav_server.cli",
            "--http-port",
            str(self.http_port),
            "--grpc-port",
            str(self.grpc_port),
            "--models-dir",
            str(self.models_dir),
            "--data-dir",
            str(self.data_dir),
            *self.args,
        ]
        env = {**os.environ, "OMP_NUM_THREADS": "1"}
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self.log.open("wb"), env=env)
        self.wait("/readyz" if wait_ready else "/healthz")
        return self

    def wait(self, path: str, timeout: float = 60.0) -> None:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited {self.process.returncode}: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + path, timeout=1.0).status_code == 200:
                    return
            except httpx.TransportError:
                pass
            time.sleep(0.1)
        raise TimeoutError(f"{path} not 200 after {timeout} s: {self.log.read_text()[-3000:]}")

    def stop(self, sig=signal.SIGTERM) -> int:
        self.process.send_signal(sig)
        try:
            return self.process.wait(timeout=30)
        except subprocess.TimeoutExpired:
            self.process.kill()
            return self.process.wait()


LIMITS = ("--session-ttl", "3", "--max-sessions", "8", "--max-body-mb", "4")  # to reach expiry, 429 and 413


@pytest.fixture(scope="session")
def server(tiny_models_dir, tmp_path_factory):
    """The shared server: short session TTL, a small session cap and body limit to reach 413/429."""
    data_dir = tmp_path_factory.mktemp("server") / "data"
    proc = ServerProcess(tiny_models_dir, data_dir, LIMITS).start()
    yield proc
    proc.stop()


@pytest.fixture(scope="session")
def rest(server):
    from diffnav_client import DiffnavClient

    with DiffnavClient(server.url, transport="rest") as client:
        yield client


@pytest.fixture(scope="session")
def grpc_client(server):
    from diffnav_client import DiffnavClient

    with DiffnavClient(server.grpc, transport="grpc") as client:
        yield client
