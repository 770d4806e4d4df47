"""The serving stack and the client SDK import without torch (and the client without the server)."""

import subprocess
import sys

CHECK = """
import sys
{imports}
loaded = sorted(m for m in ({banned}) if m in sys.modules)
print(",".join(loaded))
"""


def loaded_after(imports: str, banned: tuple[str, ...]) -> list[str]:
    code = CHECK.format(imports=imports, banned=", ".join(repr(b) for b in banned) + ",")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return [m for m in out.strip().split(",") if m]


def test_server_never_imports_torch():
    imports = "import diffnav_server.app, diffnav_server.cli, diffnav_server.grpc_service"
    assert loaded_after(imports, ("torch",)) == []


def test_client_needs_only_its_own_dependencies():
    imports = "import diffnav_client, diffnav_client.load"
    banned = ("torch", "onnxruntime", "diffnav", "diffnav_server", "fastapi", "yaml")
    assert loaded_after(imports, banned) == []


def test_client_distribution_declares_only_the_sdk_dependencies():
    import tomllib
    from pathlib import Path

    client = Path(__file__).resolve().parents[2] / "client"
    project = tomllib.loads((client / "pyproject.toml").read_text())["project"]
    names = {d.split(">")[0].split("=")[0].split("[")[0] for d in project["dependencies"]}
    assert project["name"] == "diffnav-client"
    assert names == {"numpy", "httpx", "grpcio", "protobuf", "hdrhistogram"}
    assert project["scripts"]["diffnav-load"] == "diffnav_client.load:main"
