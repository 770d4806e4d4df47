"""Shapes, encoder reuse, map_index batching, heading wrapping and export of both models."""

import numpy as np
import pytest
import torch

from diffnav.nn import build_model
from diffnav.sim.worlds import rasterize, sample_world

HORIZON = {"localizer": 1, "joint": 32}


def inputs(model, maps: int, batch: int, seed: int = 0):
    """Random but valid denoiser inputs; returns (occupancy, non-feature inputs by name)."""
    rng = np.random.default_rng(seed)
    occ = np.stack([rasterize(sample_world("circles", rng)) for _ in range(maps)]).astype(np.float32)
    n = HORIZON[model.kind]
    x = np.concatenate([rng.uniform(-1, 1, (batch, n, 2)), rng.uniform(-np.pi, np.pi, (batch, n, 1))], -1)
    scan = rng.uniform(0.05, 1.5, (batch, 64))
    scan[:, ::5] = 4.0  # some rays hit nothing
    named = {
        "x": torch.tensor(x, dtype=torch.float32),
        "sigma": torch.tensor(np.exp(rng.normal(-1.2, 1.2, batch)), dtype=torch.float32),
        "scan": torch.tensor(scan, dtype=torch.float32),
        "goal": torch.tensor(rng.uniform(-1, 1, (batch, 3)), dtype=torch.float32),
        "map_index": torch.tensor(rng.integers(0, maps, batch)),
    }
    return torch.from_numpy(occ)[:, None], named


def call(model, named, features):
    args = [named[n] for n in model.input_names if not n.endswith("_features")]
    return model.denoiser(*args, *features)


@pytest.fixture(params=["localizer", "joint"])
def model(request, tiny_configs):
    torch.manual_seed(0)
    m = build_model(request.param, tiny_configs[request.param]).eval()
    # The output layers start at zero (EDM practice); perturb them so the tests see the whole network.
    with torch.no_grad():
        for p in m.parameters():
            p.add_(0.05 * torch.randn_like(p))
    return m


def test_shapes_and_wrapped_headings(model):
    occ, named = inputs(model, maps=3, batch=7)
    features = model.encoder(occ)
    assert len(features) == (1 if model.kind == "localizer" else 2)
    assert all(f.shape[0] == 3 and f.ndim == 4 for f in features)
    out = call(model, named, features)
    assert out.shape == (7, HORIZON[model.kind], 3)
    assert torch.isfinite(out).all()
    assert (out[..., 2] > -np.pi).all() and (out[..., 2] <= np.pi).all()
    assert [n for n in model.input_names[:2]] == ["x", "sigma"]


def test_encoder_reuse_equals_recomputation(model):
    """Features of a map batch, cached and reused across calls, equal a fresh encoding per map."""
    occ, named = inputs(model, maps=3, batch=6)
    with torch.no_grad():
        cached = model.encoder(occ)
        first = call(model, named, cached)
        second = call(model, named, cached)
        for m in range(3):
            alone = model.encoder(occ[m : m + 1])
            for f_all, f_one in zip(cached, alone, strict=True):
                torch.testing.assert_close(f_all[m : m + 1], f_one, atol=1e-5, rtol=1e-5)
        fresh = call(model, named, model.encoder(occ))
    torch.testing.assert_close(first, second, atol=0, rtol=0)
    torch.testing.assert_close(first, fresh, atol=1e-6, rtol=1e-5)


def test_map_index_gathering_equals_per_map_calls(model):
    occ, named = inputs(model, maps=3, batch=9)
    with torch.no_grad():
        features = model.encoder(occ)
        batched = call(model, named, features)
        for b in range(9):
            m = int(named["map_index"][b])
            one = {k: v[b : b + 1] for k, v in named.items()}
            one["map_index"] = torch.tensor([0])
            single = call(model, one, [f[m : m + 1] for f in features])
            torch.testing.assert_close(batched[b : b + 1], single, atol=1e-5, rtol=1e-4)


def test_scan_and_map_change_the_output(model):
    """The conditioning is used: another map or another scan gives another denoising."""
    occ, named = inputs(model, maps=2, batch=4)
    with torch.no_grad():
        features = model.encoder(occ)
        base = call(model, named, features)
        other_scan = dict(named, scan=named["scan"].flip(1))
        other_map = dict(named, map_index=1 - named["map_index"].clamp(max=1))
        assert (call(model, other_scan, features) - base).abs().max() > 1e-4
        assert (call(model, other_map, features) - base).abs().max() > 1e-4


def test_torchscript_trace_and_onnx_export_match_eager(model, tmp_path):
    import onnxruntime as ort

    occ, named = inputs(model, maps=2, batch=5)
    with torch.no_grad():
        features = model.encoder(occ)
        args = tuple(named[n] for n in model.input_names if not n.endswith("_features")) + tuple(features)
        ref = model.denoiser(*args)
        traced = torch.jit.trace(model.denoiser, args)
        torch.testing.assert_close(traced(*args), ref, atol=1e-5, rtol=1e-5)
        path = tmp_path / "denoiser.onnx"
        torch.onnx.export(
            model.denoiser,
            args,
            path,
            input_names=list(model.input_names),
            output_names=["denoised"],
            opset_version=17,
            dynamo=False,
            dynamic_axes={n: {0: "batch"} for n in model.input_names},
        )
    session = ort.InferenceSession(str(path), providers=["CPUExecutionProvider"])
    occ2, named2 = inputs(model, maps=2, batch=3, seed=1)  # another batch size through the same graph
    with torch.no_grad():
        features2 = model.encoder(occ2)
        args2 = tuple(named2[n] for n in model.input_names if not n.endswith("_features")) + tuple(features2)
        ref2 = model.denoiser(*args2).numpy()
    got = session.run(None, {n: a.numpy() for n, a in zip(model.input_names, args2, strict=True)})[0]
    np.testing.assert_allclose(got, ref2, atol=1e-4)


def test_joint_first_pose_is_the_localizer_and_last_position_the_goal(tiny_configs):
    """With the localizer's weights, the joint model denoises the first pose exactly like the localizer."""
    torch.manual_seed(1)
    localizer = build_model("localizer", tiny_configs["localizer"]).eval()
    with torch.no_grad():
        for p in localizer.parameters():
            p.add_(0.05 * torch.randn_like(p))
    joint = build_model("joint", tiny_configs["joint"]).eval()
    joint.init_from_localizer(localizer)
    occ, named = inputs(joint, maps=2, batch=5)
    with torch.no_grad():
        path = call(joint, named, joint.encoder(occ))
        one = dict(named, x=named["x"][:, :1])
        pose = localizer.denoiser(
            one["x"], one["sigma"], one["scan"], one["map_index"], *localizer.encoder(occ)
        )
    torch.testing.assert_close(path[:, 0], pose[:, 0], atol=1e-5, rtol=1e-5)
    torch.testing.assert_close(path[:, -1, :2], named["goal"][:, :2])


def test_path_loss_does_not_reach_the_localizer_branch(tiny_configs):
    joint = build_model("joint", tiny_configs["joint"])
    occ, named = inputs(joint, maps=2, batch=4)
    args = [named[n] for n in joint.input_names if not n.endswith("_features")]
    d = joint.denoiser.vector(*args, *joint.encoder(occ))
    d[:, 1:].square().sum().backward()
    branch = list(joint.denoiser.net.branch.parameters()) + list(joint.encoder.loc.parameters())
    assert all(p.grad is None or p.grad.abs().max() == 0 for p in branch)
    assert any(p.grad is not None and p.grad.abs().max() > 0 for p in joint.denoiser.net.unet.parameters())
