"""Feature sampling and ray endpoints against independent numpy computations and F.grid_sample."""

import numpy as np
import torch

from diffnav.constants import NUM_RAYS
from diffnav.nn.sampling import ray_endpoints, sample_features


def numpy_bilinear(feat: np.ndarray, x: float, y: float) -> np.ndarray:
    """Bilinear interpolation of feat (C, H, W) between cell centers, zero outside (align_corners=False)."""
    channels, height, width = feat.shape
    out = np.zeros(channels)
    for i in range(-1, height + 1):
        for j in range(-1, width + 1):
            wx = max(0.0, 1.0 - abs(x - (-1.0 + (j + 0.5) * 2.0 / width)) * width / 2.0)
            wy = max(0.0, 1.0 - abs(y - (-1.0 + (i + 0.5) * 2.0 / height)) * height / 2.0)
            if wx * wy > 0 and 0 <= i < height and 0 <= j < width:
                out += wx * wy * feat[:, i, j]
    return out


def test_sample_features_matches_numpy_bilinear_and_zero_outside():
    rng = np.random.default_rng(0)
    feats = rng.normal(size=(3, 5, 8, 8)).astype(np.float32)  # (M, C, H, W)
    points = rng.uniform(-1.2, 1.2, size=(4, 6, 2)).astype(np.float32)  # some outside the map
    points[0, 0] = (3.5, -3.9)  # far outside: zero features
    map_index = np.array([2, 0, 1, 2])
    got = sample_features(
        torch.from_numpy(feats), torch.from_numpy(map_index), torch.from_numpy(points)
    ).numpy()
    for b in range(4):
        for p in range(6):
            want = numpy_bilinear(feats[map_index[b]], *points[b, p])
            np.testing.assert_allclose(got[b, p], want, atol=1e-5)
    np.testing.assert_array_equal(got[0, 0], 0.0)


def test_sample_features_equals_grid_sample_on_gathered_maps():
    torch.manual_seed(0)
    feats = torch.randn(2, 4, 16, 16)
    points = torch.rand(5, 7, 2) * 2.4 - 1.2
    map_index = torch.tensor([1, 0, 0, 1, 1])
    ref = torch.nn.functional.grid_sample(
        feats[map_index], points[:, None], align_corners=False, padding_mode="zeros"
    )  # (B, C, 1, P)
    got = sample_features(feats, map_index, points)
    torch.testing.assert_close(got, ref[:, :, 0].transpose(1, 2), atol=1e-5, rtol=1e-5)


def test_world_xy_reaches_the_cell_with_row_y_and_column_x():
    feats = torch.zeros(1, 1, 64, 64)
    feats[0, 0, 10, 50] = 1.0  # row 10 is y, column 50 is x
    x = -1.0 + (50 + 0.5) * 2 / 64
    y = -1.0 + (10 + 0.5) * 2 / 64
    got = sample_features(feats, torch.tensor([0]), torch.tensor([[[x, y], [y, x]]]))
    assert got[0, 0, 0] == 1.0 and got[0, 1, 0] == 0.0


def test_ray_endpoints_match_numpy():
    rng = np.random.default_rng(1)
    pose = rng.uniform(-1, 1, size=(3, 3))
    scan = rng.uniform(0.0, 4.0, size=(3, NUM_RAYS))
    got = ray_endpoints(torch.tensor(pose), torch.tensor(scan)).numpy()
    for b in range(3):
        for k in range(NUM_RAYS):
            angle = pose[b, 2] + 2 * np.pi * k / NUM_RAYS
            want = pose[b, :2] + scan[b, k] * np.array([np.cos(angle), np.sin(angle)])
            np.testing.assert_allclose(got[b, k], want, atol=1e-9)
