"""Helpers of the cluster tests: `diffnav serve` as a real process, its descendants, scenes, polling."""

import os
import signal
import subprocess
import sys
import time
from dataclasses import dataclass, field
from pathlib import Path

import httpx
from diffnav_client.load import synthetic_scenario
from ports import free_ports


def descendants(pid: int) -> set[int]:
    """Every live process below `pid` (from /proc: Ray's GCS, raylet, workers, agents)."""
    children: dict[int, list[int]] = {}
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        ppid = int(stat.rsplit(")", 1)[1].split()[1])
        children.setdefault(ppid, []).append(int(entry))
    found, todo = set(), [pid]
    while todo:
        for child in children.get(todo.pop(), ()):
            if child not in found:
                found.add(child)
                todo.append(child)
    return found


def alive(pid: int) -> bool:
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except OSError:
        return False
    return state != "Z"


@dataclass
class Server:
    """One `diffnav serve` subprocess (with `args`, e.g. --replicas 2); `url` REST, `grpc` host:port."""

    models_dir: Path
    data_dir: Path
    args: tuple[str, ...] = ()
    process: subprocess.Popen | None = None
    env: dict = field(default_factory=dict)

    def start(self, timeout: float = 120.0) -> "Server":
        self.http_port, self.grpc_port = free_ports(2)
        self.url, self.grpc = f"http://127.0.0.1:{self.http_port}", f"127.0.0.1:{self.grpc_port}"
        self.log = self.data_dir.parent / f"server-{self.http_port}.log"
        cmd = [sys.executable, "-m", "diffnav_server.cli", "--http-port", str(self.http_port)]
        cmd += ["--grpc-port", str(self.grpc_port), "--models-dir", str(self.models_dir)]
        cmd += ["--data-dir", str(self.data_dir), *self.args]
        env = {**os.environ, "OMP_NUM_THREADS": "1", **self.env}
        self.process = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=self.log.open("wb"), env=env)
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.process.poll() is not None:
                raise RuntimeError(f"server exited {self.process.returncode}: {self.log.read_text()[-3000:]}")
            try:
                if httpx.get(self.url + "/readyz", timeout=1.0).status_code == 200:
                    return self
            except httpx.TransportError:
                pass
            time.sleep(0.2)
        self.process.kill()
        raise TimeoutError(f"not ready after {timeout} s: {self.log.read_text()[-3000:]}")

    def stop(self, sig=signal.SIGTERM, timeout: float = 60.0) -> int:
        self.process.send_signal(sig)
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            for pid in descendants(self.process.pid):
                os.kill(pid, signal.SIGKILL)
            self.process.kill()
            return self.process.wait()


def scene(k: int) -> dict:
    """The load tester's scene; k > 0 changes the resolution a little: another map, another id."""
    return synthetic_scenario(resolution=0.05 + 0.001 * k)


def wait_for(condition, timeout: float = 10.0, every: float = 0.2):
    """The first truthy value of `condition()` within `timeout` seconds (else the last value)."""
    deadline = time.monotonic() + timeout
    while True:
        value = condition()
        if value or time.monotonic() > deadline:
            return value
        time.sleep(every)
