"""LIDAR: exact grid traversal agrees with cell-by-cell ray-box tests and brute-force fine marching."""

import numpy as np
import pytest

from diffnav.constants import NUM_RAYS, RAY_ANGLES
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.worlds import rasterize, sample_world

STEP = 2e-4


def _march(occ: np.ndarray, pose: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """First point along each ray (fine steps) that lies in an occupied cell.  # (R,)"""
    size = occ.shape[0]
    t = np.arange(0.0, 4.0, STEP)
    theta = pose[2] + angles[:, None]
    x = pose[0] + t * np.cos(theta)  # (R, T)
    y = pose[1] + t * np.sin(theta)
    j = np.floor((x + 1) * size / 2).astype(int)
    i = np.floor((y + 1) * size / 2).astype(int)
    inside = (i >= 0) & (i < size) & (j >= 0) & (j < size)
    hit = np.zeros_like(inside)
    hit[inside] = occ[i[inside], j[inside]]
    first = np.argmax(hit, axis=1)
    return np.where(hit.any(axis=1), t[first], np.inf)


def _slab(occ: np.ndarray, pose: np.ndarray, angles: np.ndarray) -> np.ndarray:
    """Nearest entry into any occupied cell square by ray-box intersection, cell by cell.  # (R,)"""
    c = 2.0 / occ.shape[0]
    i, j = np.nonzero(occ)
    x_lo, y_lo = -1 + j * c, -1 + i * c  # (K,)
    theta = pose[2] + angles[:, None]
    dx, dy = np.cos(theta), np.sin(theta)  # (R, 1)
    tx = np.stack([(x_lo - pose[0]) / dx, (x_lo + c - pose[0]) / dx])  # (2, R, K)
    ty = np.stack([(y_lo - pose[1]) / dy, (y_lo + c - pose[1]) / dy])
    t_near = np.maximum(tx.min(0), ty.min(0))
    t_far = np.minimum(tx.max(0), ty.max(0))
    entry = np.where((t_near < t_far) & (t_far > 0), np.maximum(t_near, 0.0), np.inf)
    return entry.min(axis=1)


def _random_rasters(seed: int, count: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    occ = np.stack([rasterize(sample_world("both", rng)) for _ in range(count)])
    occ |= rng.random(occ.shape) < 0.02  # isolated single cells too
    return occ


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_raycast_matches_brute_force(seed):
    rng = np.random.default_rng(seed)
    occ = _random_rasters(seed, 4)
    poses = np.concatenate([rng.uniform(-1, 1, (12, 2)), rng.uniform(-np.pi, np.pi, (12, 1))], axis=1)
    map_index = rng.integers(0, 4, 12)
    angles = np.array(RAY_ANGLES)
    ranges = raycast(occ, poses, map_index=map_index)
    assert ranges.shape == (12, NUM_RAYS)
    for b in range(12):
        np.testing.assert_allclose(ranges[b], _slab(occ[map_index[b]], poses[b], angles), rtol=0, atol=1e-9)
        marched = _march(occ[map_index[b]], poses[b], angles)
        # The marcher finds the entry up to one step late; it may miss a corner grazed for
        # less than a step, never the other way round.
        finite = np.isfinite(marched)
        assert np.isfinite(ranges[b][finite]).all()
        assert np.all(marched[finite] - ranges[b][finite] >= -1e-9)
        assert np.all(marched[finite] - ranges[b][finite] <= STEP + 1e-9)
        assert np.mean(np.isfinite(ranges[b]) & ~finite) < 0.05


def test_robot_outside_map_sees_it_and_axis_aligned_rays():
    occ = np.zeros((64, 64), bool)
    occ[30:34, 30:34] = True  # x, y in [-0.0625, 0.0625)
    pose = np.array([-1.5, 0.0, 0.0])
    ranges = raycast(occ, pose, angles=np.array([0.0, np.pi / 2, np.pi]))
    np.testing.assert_allclose(ranges[0], 1.5 - 0.0625)
    assert np.isinf(ranges[1:]).all()
    inside = raycast(occ, np.array([0.5, 0.01, np.pi]))
    np.testing.assert_allclose(inside[0], 0.5 - 0.0625)


def test_pose_in_obstacle_gives_zero_and_shared_raster_shapes():
    occ = _random_rasters(7, 1)[0]
    i, j = np.argwhere(occ)[0]
    pose = np.array([-1 + (j + 0.5) / 32, -1 + (i + 0.5) / 32, 0.3])
    assert (raycast(occ, pose) == 0).all()
    poses = np.tile(pose, (5, 1))
    assert raycast(occ, poses).shape == (5, NUM_RAYS)
    with pytest.raises(ValueError, match="map_index"):
        raycast(np.stack([occ] * 3), poses)
    with pytest.raises(ValueError, match="finite"):
        raycast(occ, np.array([np.nan, 0, 0]))


def test_range_noise_keeps_inf_and_is_nonnegative():
    rng = np.random.default_rng(0)
    ranges = np.array([0.0, 0.5, np.inf, 1.0] * 1000)
    noisy = add_range_noise(ranges, rng, std=0.05)
    assert np.isinf(noisy[2::4]).all() and (noisy >= 0).all()
    assert abs(np.std(noisy[1::4] - 0.5) - 0.05) < 0.005
