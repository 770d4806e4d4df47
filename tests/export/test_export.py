"""Exported bundles: ONNX Runtime and TorchScript agree with the torch modules; manifests are honest."""

import json

import numpy as np
import onnxruntime as ort
import pytest
import torch
import typer
from diffnav_export.cli import export_command
from diffnav_export.graphs import example_inputs
from diffnav_export.manifest import MANIFEST_FILE, SamplerDefaults, sha256_file, verify_bundle
from typer.testing import CliRunner

from diffnav.diffusion.sampler import Churn, Solver

SIZES = [(1, 1), (3, 7), (2, 33)]  # (M maps, B samples), M != B


def _max_error(a: np.ndarray, b: np.ndarray, key: str) -> float:
    diff = np.abs(a - b)
    if key == "denoiser":  # headings: compare on the circle
        diff[..., 2] = np.minimum(diff[..., 2], 2 * np.pi - diff[..., 2])
    return float(diff.max())


@pytest.mark.parametrize("kind", ["localizer", "joint"])
@pytest.mark.parametrize("key", ["encoder", "denoiser"])
def test_onnx_and_torchscript_match_torch(tiny_models, tiny_models_dir, kind, key):
    model = tiny_models[kind]
    bundle = tiny_models_dir / kind
    manifest = verify_bundle(bundle)
    graph = manifest.graphs[key]
    session = ort.InferenceSession(str(bundle / graph.onnx), providers=["CPUExecutionProvider"])
    scripted = torch.jit.load(str(bundle / graph.torchscript))
    names = [t.name for t in graph.inputs]
    generator = torch.Generator().manual_seed(42)
    for num_maps, batch in SIZES:
        args = example_inputs(model, num_maps, batch, generator)[key]
        with torch.no_grad():
            expected = getattr(model, key)(*args)
            traced = scripted(*args)
        expected = expected if isinstance(expected, tuple) else (expected,)
        traced = traced if isinstance(traced, tuple) else (traced,)
        feeds = {n: a.numpy() for n, a in zip(names, args, strict=True)}
        wanted = {i.name for i in session.get_inputs()}
        onnx_out = session.run(None, {n: v for n, v in feeds.items() if n in wanted})
        assert len(onnx_out) == len(expected) == len(traced) == len(graph.outputs)
        for spec, ref, a, b in zip(graph.outputs, expected, onnx_out, traced, strict=True):
            ref = ref.numpy()
            rows = num_maps if spec.shape[0] == "M" else batch
            assert a.shape == ref.shape == (rows, *spec.shape[1:])
            assert a.dtype == np.dtype(spec.dtype)
            assert _max_error(a, ref, key) < 1e-4, (kind, key, num_maps, batch)
            assert _max_error(b.numpy(), ref, key) < 1e-4, (kind, key, num_maps, batch)


def test_manifest_describes_the_files(tiny_models, tiny_models_dir):
    for kind, model in tiny_models.items():
        bundle = tiny_models_dir / kind
        d = json.loads((bundle / MANIFEST_FILE).read_text())
        on_disk = {p.name for p in bundle.iterdir()} - {MANIFEST_FILE}
        assert set(d["files"]) == on_disk == {"encoder.onnx", "denoiser.onnx", "encoder.pt", "denoiser.pt"}
        assert all(d["files"][f] == sha256_file(bundle / f) for f in on_disk)
        assert d["kind"] == kind and d["horizon"] == (1 if kind == "localizer" else 32)
        assert d["parameters"]["total"] == sum(p.numel() for p in model.parameters())
        assert d["default"] == (kind == "joint")
        for key, graph in d["graphs"].items():
            session = ort.InferenceSession(str(bundle / graph["onnx"]), providers=["CPUExecutionProvider"])
            declared = {t["name"]: t for t in graph["inputs"]}
            for i in session.get_inputs():  # the ONNX graph's dynamic axes carry the manifest's names
                assert i.shape == declared[i.name]["shape"], (key, i.name)
            assert [o.name for o in session.get_outputs()] == [t["name"] for t in graph["outputs"]]


def test_older_manifests_sampler_threshold_still_reads():
    # Bundles up to 0.3 named the stochastic threshold churn_min_steps (churn was the only option).
    old = {"localize_steps": 10, "plan_steps": 5, "replan_steps": 1, "replan_sigma": 0.05, "heun": True}
    old |= {"churn": 40.0, "churn_sigma_min": 0.05, "churn_min_steps": 10}
    sampler = SamplerDefaults.from_dict(old)
    assert sampler.stochastic_min_steps == 10 and sampler.solver_for(9) == Solver("heun")
    assert sampler.solver_for(10) == Solver("heun", churn=Churn(S_churn=40.0, S_min=0.05))
    with pytest.raises(TypeError):
        SamplerDefaults.from_dict(old | {"S_churn": 1.0})  # unknown fields are not silently dropped
    with pytest.raises(ValueError, match="sde_eta"):
        SamplerDefaults.from_dict(old | {"sde_eta": -0.5})


def test_export_command_writes_a_bundle_from_a_run(tmp_path, tiny_models):
    from diffnav.train.checkpoint import save_model_file

    model = tiny_models["localizer"]
    run = tmp_path / "run"
    run.mkdir()
    info = {"sampler": {"sigma_max": 3.0, "rho": 5.0, "plan_steps": 7}}
    save_model_file(run, model, model.state_dict(), info)
    (run / "MODEL.md").write_text("# tiny localizer\n")
    out = tmp_path / "models" / "loc"
    out.mkdir(parents=True)
    (out / "stale.txt").write_text("replaced atomically")  # an older bundle in the way
    app = typer.Typer()
    app.command()(export_command)
    result = CliRunner().invoke(app, [str(run), "--out", str(out), "--version", "3"])
    assert result.exit_code == 0, result.output
    manifest = verify_bundle(out)
    assert (manifest.name, manifest.version, manifest.kind) == ("loc", "3", "localizer")
    assert (manifest.schedule.sigma_max, manifest.schedule.rho, manifest.sampler.plan_steps) == (3.0, 5.0, 7)
    assert (out / "MODEL.md").read_text() == "# tiny localizer\n" and "MODEL.md" in manifest.files
    assert not (out / "stale.txt").exists()
    assert [p.name for p in out.parent.iterdir()] == ["loc"]  # no temporary directories left
    assert manifest.sampler.solver_for(100) == Solver("euler")  # deterministic unless asked
    churn = ["--churn", "40", "--churn-sigma-min", "0.05", "--churn-min-steps", "10"]  # 0.3's command
    again = CliRunner().invoke(app, [str(run), "--out", str(out), "--sigma-max", "2.5", *churn])
    assert again.exit_code == 0, again.output
    manifest = verify_bundle(out)
    assert (manifest.schedule.sigma_max, manifest.schedule.rho, manifest.sampler.plan_steps) == (2.5, 5.0, 7)
    assert manifest.sampler.solver_for(9) == Solver("euler")
    assert manifest.sampler.solver_for(10) == Solver("euler", churn=Churn(S_churn=40.0, S_min=0.05))
    sde_options = ["--sde-eta", "0.75", "--stochastic-min-steps", "10", "--lower-order-final"]
    sde = CliRunner().invoke(app, [str(run), "--out", str(out), *churn[:4], *sde_options])
    assert sde.exit_code == 0, sde.output
    manifest = verify_bundle(out)
    assert manifest.sampler.solver_for(9) == Solver("euler", lower_order_final=True)
    assert manifest.sampler.solver_for(10) == Solver("dpmpp_2m_sde", eta=0.75)  # replaces churn
    stop = CliRunner().invoke(app, [str(run), "--out", str(out), "--stop-at-sigma-min"])
    assert stop.exit_code == 0, stop.output
    manifest = verify_bundle(out)  # the other choices come from the run, not from the last export
    assert manifest.sampler.solver_for(9) == Solver("euler", stop_at_sigma_min=True)
    missing = CliRunner().invoke(app, [str(tmp_path / "nope"), "--out", str(out)])
    assert missing.exit_code != 0 and "is not a directory" in missing.output
