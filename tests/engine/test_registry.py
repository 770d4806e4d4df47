"""Registry: verified loading, corrupt bundles refused, versions, defaults, no torch on the ONNX path."""

import json
import logging
import shutil
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from diffnav_export.manifest import MANIFEST_FILE, sha256_file
from diffnav_server.engine.errors import NotFoundError
from diffnav_server.registry import Registry

REPO = Path(__file__).resolve().parents[2]


def _copy(src: Path, dst: Path, **manifest_changes) -> Path:
    shutil.copytree(src, dst)
    path = dst / MANIFEST_FILE
    d = json.loads(path.read_text()) | manifest_changes
    path.write_text(json.dumps(d))
    return dst


def _bundles(tiny_models_dir: Path, models: Path, *specs: tuple) -> Path:
    """Copies of the tiny bundles under `models`, one per (kind, folder, version, default, month):
    made in month `month` of 2026, so that newness follows the months."""
    for kind, folder, version, default, month in specs:
        created = f"2026-{month:02d}-01T00:00:00"
        _copy(tiny_models_dir / kind, models / folder, version=version, default=default, created=created)
    return models


def test_corrupt_bundles_are_refused_while_good_ones_load(tiny_models_dir, tmp_path, caplog):
    models = tmp_path / "models"
    _copy(tiny_models_dir / "joint", models / "good")
    flipped = _copy(tiny_models_dir / "joint", models / "flipped", version="flipped")
    blob = bytearray((flipped / "denoiser.onnx").read_bytes())
    blob[len(blob) // 2] ^= 0xFF
    (flipped / "denoiser.onnx").write_bytes(bytes(blob))
    (_copy(tiny_models_dir / "localizer", models / "missing") / "encoder.pt").unlink()
    (_copy(tiny_models_dir / "localizer", models / "garbled") / MANIFEST_FILE).write_text("{not json")
    _copy(tiny_models_dir / "localizer", models / "wrongkind", kind="planner")
    garbage = _copy(tiny_models_dir / "localizer", models / "garbage")
    (garbage / "encoder.onnx").write_bytes(b"not an onnx graph")
    d = json.loads((garbage / MANIFEST_FILE).read_text())
    d["files"]["encoder.onnx"] = sha256_file(garbage / "encoder.onnx")  # consistent checksums, bad graph
    (garbage / MANIFEST_FILE).write_text(json.dumps(d))
    with caplog.at_level(logging.ERROR):
        registry = Registry(models)
        assert registry.rescan() == ["joint@test"]
    assert [m.ref for m in registry.models()] == ["joint@test"]
    assert {Path(p).name for p in registry.refused} == {
        "flipped",
        "missing",
        "garbled",
        "wrongkind",
        "garbage",
    }
    assert "checksum mismatch for denoiser.onnx" in registry.refused[str((models / "flipped").resolve())]
    assert "missing file encoder.pt" in registry.refused[str((models / "missing").resolve())]
    assert "cannot open the encoder graph" in registry.refused[str((models / "garbage").resolve())]
    assert sum("refused model bundle" in r.message for r in caplog.records) == 5


def test_names_versions_and_default(tiny_models_dir, tmp_path):
    models = _bundles(
        tiny_models_dir,
        tmp_path / "models",
        ("joint", "j1", "1", False, 1),
        ("joint", "j2", "2", False, 2),
        ("localizer", "loc", "9", False, 3),
    )
    registry = Registry(models)
    assert sorted(registry.rescan()) == ["joint@1", "joint@2", "localizer@9"]
    assert registry.get("joint").ref == "joint@2"  # a bare name is its newest version
    assert registry.get("joint@1").ref == "joint@1"
    assert registry.get().ref == "joint@2"  # no flag: the newest joint model, not the newest overall
    assert registry.get(kind="localizer").ref == "localizer@9"
    assert [m.default for m in registry.models()] == [False, True, False]
    with pytest.raises(NotFoundError):
        registry.get("joint@3")
    with pytest.raises(NotFoundError):
        registry.get("nope")
    # Loading while serving: a flagged bundle becomes the default, and rescans skip known bundles.
    flagged = _copy(tiny_models_dir / "joint", tmp_path / "incoming", version="0", default=True)
    registry.load(flagged)
    assert registry.get().ref == "joint@0"
    assert registry.rescan() == []


def test_a_flagged_localizer_is_the_default_localizer_and_never_the_servers_default(
    tiny_models_dir, tmp_path
):
    models = _bundles(
        tiny_models_dir,
        tmp_path / "models",
        ("joint", "j", "1", False, 1),
        ("localizer", "small", "1", True, 2),
        ("localizer", "big", "2", False, 3),
    )
    registry = Registry(models)
    registry.rescan()
    assert registry.get(kind="localizer").ref == "localizer@1"  # flagged, though older
    assert registry.get().ref == "joint@1"  # the flag on a localizer does not displace the joint model
    assert [m.ref for m in registry.models() if m.default] == ["joint@1"]
    only = _bundles(
        tiny_models_dir,
        tmp_path / "only",
        ("localizer", "a", "1", False, 1),
        ("localizer", "b", "2", False, 2),
    )
    localizers = Registry(only)
    localizers.rescan()
    assert localizers.get().ref == "localizer@2"  # no joint model: the newest of all


def test_torchscript_backend_matches_onnx(tiny_models_dir):
    registries = {b: Registry(tiny_models_dir, backend=b) for b in ("onnx", "torchscript")}
    for r in registries.values():
        r.rescan()
    rng = np.random.default_rng(0)
    occupancy = (rng.random((2, 1, 64, 64)) < 0.2).astype(np.float32)
    for ref in ("joint@test", "localizer@test"):
        n = registries["onnx"].get(ref).manifest.horizon
        feeds = {
            "x": rng.uniform(-1, 1, (5, n, 3)).astype(np.float32),
            "sigma": np.full(5, 0.3, np.float32),
            "scan": rng.uniform(0, 2, (5, 64)).astype(np.float32),
            "goal": rng.uniform(-1, 1, (5, 3)).astype(np.float32),
            "map_index": np.array([0, 1, 1, 0, 1]),
        }
        outs = {}
        for backend, r in registries.items():
            m = r.get(ref)
            features = dict(zip(m.encoder.output_names, m.encoder.run({"occupancy": occupancy}), strict=True))
            outs[backend] = m.denoiser.run(feeds | features)[0]
        assert outs["onnx"].shape == (5, n, 3)
        np.testing.assert_allclose(outs["onnx"], outs["torchscript"], atol=1e-4)


def test_engine_import_leaves_torch_out():
    code = "import sys, diffnav_server.engine, diffnav_server.registry; print('torch' in sys.modules)"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.strip() == "False"


def test_the_registry_imports_first():
    """A script that starts with the registry gets it and then the engine (the engine imports the
    registry, which loads graphs through the engine package's backends)."""
    code = (
        "from diffnav_server.registry import Registry\n"
        "from diffnav_server.engine import Engine, EngineLimits\n"
        "print(Registry.__name__, Engine.__name__, EngineLimits.__name__)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=REPO, check=True)
    assert out.stdout.split() == ["Registry", "Engine", "EngineLimits"]
