"""schemathesis with every check against a live server: the OpenAPI document says what the server
enforces (no schema-valid request refused, no invalid one accepted, documented statuses, headers
and bodies only, a correct Allow on 405), and no request is a server error. The response-time
check only catches hung requests here (120 s, not 10 s): latency under load is benchmarks/' job.

The rules JSON Schema cannot state are taught to the generator by st_hooks.py; schemathesis.toml
counts 413 as a rejection and the contract's 503 (overload, deadlines) as no server error.
"""

import os
import re
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from tests.server.conftest import ServerProcess

HERE = Path(__file__).resolve().parent
MAX_EXAMPLES = 50  # per operation and phase: ~2,500 cases, under a minute on 2 cores
SEED = 18  # fixed, so a failure in CI replays here


@pytest.fixture(scope="module")
def server(tiny_models_dir, tmp_path_factory):
    """Default limits: the document states the defaults (--max-samples 1024, --max-steps 100)."""
    proc = ServerProcess(tiny_models_dir, tmp_path_factory.mktemp("schemathesis") / "data").start()
    yield proc
    proc.stop()


def test_schemathesis_finds_nothing(server, tmp_path):
    cmd = [
        str(Path(sys.executable).with_name("schemathesis")),
        "--config-file",
        str(HERE / "schemathesis.toml"),
        "run",
        f"{server.url}/openapi.json",
        "--checks",
        "all",
        "--max-response-time",
        "120",  # "all" would hold answers to 10 s: no timed test on a shared CPU (benchmarks/ time them)
        "--max-examples",
        str(MAX_EXAMPLES),
        "--seed",
        str(SEED),
        "--workers",
        "1",  # CPython 3.11's ast.parse is not thread-safe under hypothesis's lambda descriptions
        "--request-timeout",
        "120",
        "--generation-database",
        "none",
        "--no-color",
        "--report",
        "junit",
        "--report-dir",
        str(tmp_path),
    ]
    env = {**os.environ, "SCHEMATHESIS_HOOKS": "st_hooks", "PYTHONPATH": str(HERE)}
    run = subprocess.run(cmd, capture_output=True, text=True, env=env, cwd=tmp_path, timeout=600)
    out = run.stdout + run.stderr
    print(out[-1500:])  # the summary: phases, case count (pytest -rP shows it)
    assert run.returncode == 0, out[-12000:]
    generated = int(re.search(r"(\d+) generated", out).group(1))
    assert generated >= 12 * MAX_EXAMPLES, out[-3000:]  # every operation was exercised
    assert httpx.get(server.url + "/readyz").status_code == 200  # and the server is still up
