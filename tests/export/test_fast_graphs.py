"""The export-time rewrites compute what the training modules compute, in torch and in ONNX Runtime."""

import io
import warnings

import numpy as np
import onnxruntime as ort
import pytest
import torch
from diffnav_export.fast_graphs import fast_denoiser
from diffnav_export.fast_sampling import PointFeatureSampler, RayFeatureSampler
from diffnav_export.fast_unet1d import FastConv1d, FastConvTranspose1d, FastGroupNorm
from diffnav_export.graphs import example_inputs
from torch import nn

from diffnav.constants import NUM_RAYS
from diffnav.nn.sampling import ray_endpoints, sample_features

LENGTHS, BATCHES = (32, 8, 4), (1, 3, 7)  # each module is built for one length; the batch is dynamic
OPS = [
    (lambda: nn.Conv1d(24, 32, 5, padding=2), FastConv1d),
    (lambda: nn.Conv1d(16, 8, 3, padding=1), FastConv1d),
    (lambda: nn.Conv1d(32, 48, 3, stride=2, padding=1), FastConv1d),
    (lambda: nn.Conv1d(64, 32, 1), FastConv1d),
    (lambda: nn.ConvTranspose1d(96, 64, 4, stride=2, padding=1), FastConvTranspose1d),
    (lambda: nn.GroupNorm(8, 48), FastGroupNorm),
]


def _onnx_session(module: nn.Module, args: tuple, names: list[str]) -> ort.InferenceSession:
    """`module` exported like the bundles' graphs (batch axis 0 dynamic), opened in ONNX Runtime."""
    buffer = io.BytesIO()
    with warnings.catch_warnings(), torch.no_grad():
        warnings.simplefilter("ignore")
        torch.onnx.export(
            module, args, buffer, input_names=names, dynamic_axes={n: {0: "B"} for n in names}, dynamo=False
        )
    return ort.InferenceSession(buffer.getvalue(), providers=["CPUExecutionProvider"])


@pytest.mark.parametrize("make, fast_cls", OPS)
def test_fast_op_matches_torch_module(make, fast_cls):
    torch.manual_seed(0)
    reference = make()
    with torch.no_grad():
        for p in reference.parameters():
            p.copy_(torch.randn_like(p))  # GroupNorm's affine too, not just ones and zeros
    channels = reference.num_channels if isinstance(reference, nn.GroupNorm) else reference.in_channels
    for length in LENGTHS:
        fast = fast_cls(reference, length)
        session = _onnx_session(fast, (torch.randn(2, length, channels),), ["x"])
        for batch in BATCHES:
            x = torch.randn(batch, channels, length) * 2.0 + 0.5  # (B, C, L)
            with torch.no_grad():
                expected = reference(x).transpose(1, 2).numpy()  # (B, L_out, C_out)
                got = fast(x.transpose(1, 2)).numpy()
            assert got.shape == expected.shape
            np.testing.assert_allclose(got, expected, atol=1e-4, rtol=0)
            (onnx_out,) = session.run(None, {"x": x.transpose(1, 2).contiguous().numpy()})
            np.testing.assert_allclose(onnx_out, expected, atol=1e-4, rtol=0)


def test_fast_ops_refuse_layers_they_do_not_cover():
    with pytest.raises(ValueError):
        FastConv1d(nn.Conv1d(4, 4, 5, padding=1), 8)  # shortens the sequence
    with pytest.raises(ValueError):
        FastConv1d(nn.Conv1d(4, 4, 3, padding=2, dilation=2), 8)
    with pytest.raises(ValueError):
        FastConv1d(nn.Conv1d(4, 4, 3, stride=2, padding=1), 7)  # odd length, stride 2
    with pytest.raises(ValueError):
        FastConvTranspose1d(nn.ConvTranspose1d(4, 4, 3, stride=2), 8)


def _check_sampler(sampler, features, args, expected, names):
    """The sampler in torch and in ONNX Runtime (one session, M and B dynamic) against `expected`."""
    got = sampler(features, *args)
    torch.testing.assert_close(got, expected, atol=1e-4, rtol=0)  # endpoints differ by rounding
    session = _onnx_session(sampler, (features, *args), names)
    feeds = {i.name: t.numpy() for i, t in zip(session.get_inputs(), (features, *args), strict=True)}
    np.testing.assert_allclose(session.run(None, feeds)[0], expected.numpy(), atol=1e-4, rtol=0)


def test_ray_sampler_matches_sample_features_at_ray_endpoints():
    generator = torch.Generator().manual_seed(3)
    for num_maps, batch in ((1, 1), (3, 9), (2, 40)):
        features = torch.randn(num_maps, 5, 16, 16, generator=generator)  # (M, C, S, S)
        pose = torch.rand(batch, 3, generator=generator) * 2.4 - 1.2  # some robots off the map
        pose[:, 2] *= torch.pi
        scan = torch.rand(batch, NUM_RAYS, generator=generator) * 2.0
        scan[scan > 1.7] = 4.0  # no hit: far outside the map
        map_index = torch.randint(0, num_maps, (batch,), generator=generator)
        expected = sample_features(features, map_index, ray_endpoints(pose, scan))
        args = (map_index, pose, scan)
        _check_sampler(RayFeatureSampler(16), features, args, expected, ["f", "map_index", "pose", "scan"])


def test_point_sampler_matches_sample_features():
    generator = torch.Generator().manual_seed(4)
    for num_maps, batch in ((1, 2), (4, 7)):
        features = torch.randn(num_maps, 6, 32, 32, generator=generator)
        points = torch.rand(batch, 32, 2, generator=generator) * 2.6 - 1.3  # some off the map
        points[0, :4] = torch.tensor([[1.0, 1.0], [-1.0, -1.0], [0.999, -0.999], [5.0, -7.0]])  # edges; far
        map_index = torch.randint(0, num_maps, (batch,), generator=generator)
        expected = sample_features(features, map_index, points)
        assert float(expected[0, 3].abs().max()) == 0.0  # far off the map: zero, not a neighbour tile's
        names = ["f", "map_index", "p"]
        _check_sampler(PointFeatureSampler(32), features, (map_index, points), expected, names)


@pytest.mark.parametrize("kind", ["localizer", "joint"])
def test_fast_denoiser_matches_the_trained_denoiser(tiny_models, kind):
    model = tiny_models[kind]
    fast = fast_denoiser(model)
    assert fast is not model.denoiser
    generator = torch.Generator().manual_seed(7)
    for num_maps, batch in [(1, 1), (3, 7), (2, 33)]:
        args = example_inputs(model, num_maps, batch, generator)["denoiser"]
        with torch.no_grad():
            expected, got = model.denoiser(*args), fast(*args)
        diff = (got - expected).abs()
        diff[..., 2] = torch.minimum(diff[..., 2], 2 * torch.pi - diff[..., 2])  # headings on the circle
        assert float(diff.max()) < 1e-4, (kind, num_maps, batch)
