"""What can be checked of the Dockerfile without a Docker engine."""

import re
import tomllib
from pathlib import Path

REPO = Path(__file__).resolve().parents[2]


def instructions() -> list[tuple[str, str]]:
    """(INSTRUCTION, arguments) per Dockerfile instruction, continuation lines joined."""
    text = re.sub(r"\\\n", " ", (REPO / "Dockerfile").read_text())
    lines = [ln.strip() for ln in text.splitlines() if ln.strip() and not ln.strip().startswith("#")]
    return [(ln.split(None, 1)[0].upper(), ln.split(None, 1)[1] if " " in ln else "") for ln in lines]


def pip_installs() -> list[str]:
    """Every `pip install`/`pip wheel` command in a RUN instruction."""
    runs = [args for op, args in instructions() if op == "RUN"]
    return [
        cmd.strip() for run in runs for cmd in run.split("&&") if re.search(r"\bpip (install|wheel)\b", cmd)
    ]


def test_installs_the_package_without_extras_and_never_torch():
    text = " ".join(f"{op} {args}" for op, args in instructions()).lower()
    assert "torch" not in text and not re.search(r"(\.|diffnav)\[", text)  # no extras such as .[train]
    installs = pip_installs()
    wheel = [c for c in installs if "pip wheel" in c]
    assert len(wheel) == 1 and wheel[0].split()[-1] == "."  # the project itself, no extras
    targets = [c.split()[-1] for c in installs if "pip install" in c and "--upgrade pip" not in c]
    assert targets == ["diffnav"]  # from the built wheels only (--no-index)
    assert all("--no-index" in c for c in installs if c.endswith(" diffnav"))


def test_base_dependencies_serve_without_torch():
    """`pip wheel .` resolves exactly pyproject's base dependencies: they must be the serving stack."""
    project = tomllib.loads((REPO / "pyproject.toml").read_text())["project"]
    base = {re.split(r"[<>=\[ ;]", d)[0].lower() for d in project["dependencies"]}
    assert {
        "onnxruntime",
        "fastapi",
        "uvicorn",
        "grpcio",
        "grpcio-health-checking",
        "grpcio-reflection",
        "prometheus-client",
        "protobuf",
    } <= base
    assert "torch" not in base


def test_multi_stage_slim_non_root_ports_models_healthcheck():
    ops = instructions()
    froms = [args for op, args in ops if op == "FROM"]
    assert len(froms) == 2 and all(f.startswith("python:3.11-slim") for f in froms)
    users = [args for op, args in ops if op == "USER"]
    assert users and users[-1] not in ("root", "0")
    exposed = {p for op, args in ops if op == "EXPOSE" for p in args.split()}
    assert exposed == {"8000", "50051"}
    assert any(op == "COPY" and args.split()[-2:] == ["models", "./models"] for op, args in ops)
    health = [args for op, args in ops if op == "HEALTHCHECK"]
    assert len(health) == 1 and "/healthz" in health[0] and ":8000" in health[0]
    cmd = [args for op, args in ops if op == "CMD"][-1]
    assert '"serve"' in cmd and '"0.0.0.0"' in cmd


def test_dockerignore_keeps_local_state_out():
    ignored = {ln.strip() for ln in (REPO / ".dockerignore").read_text().splitlines()}
    assert {".git", ".venv", "data", "runs"} <= ignored
    assert "models" not in ignored  # the bundled models go into the image
