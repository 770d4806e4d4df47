"""Free-pose sampling keeps its clearance from the raster's obstacles and the border."""

import numpy as np
import pytest

from diffnav.sim.scenario import sample_free_pose
from diffnav.sim.worlds import rasterize, sample_world


def _distance_to_occupied_squares(occ: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Exact distance from points to the union of occupied cell squares.  # (P, 2) -> (P,)"""
    c = 2.0 / occ.shape[0]
    i, j = np.nonzero(occ)
    lo = np.stack([-1 + j * c, -1 + i * c], -1)  # (K, 2)
    gap = np.maximum(np.maximum(lo[None] - points[:, None], points[:, None] - (lo[None] + c)), 0.0)
    return np.linalg.norm(gap, axis=-1).min(axis=1)


@pytest.mark.parametrize("seed", [0, 1])
def test_free_poses_keep_clearance(seed):
    rng = np.random.default_rng(seed)
    occ = np.stack([rasterize(sample_world("both", rng)) for _ in range(6)])
    clearance = 0.08
    poses = sample_free_pose(occ, rng, clearance=clearance, n=50)
    assert poses.shape == (6, 50, 3)
    for m in range(6):
        assert _distance_to_occupied_squares(occ[m], poses[m, :, :2]).min() >= clearance
    assert np.abs(poses[..., :2]).max() <= 1 - clearance
    assert poses[..., 2].min() > -np.pi and poses[..., 2].max() <= np.pi
    assert sample_free_pose(occ[0], rng).shape == (3,)
    assert sample_free_pose(occ, rng).shape == (6, 3)


def test_free_poses_cover_free_space_and_full_raster_errors():
    rng = np.random.default_rng(3)
    occ = np.zeros((64, 64), bool)
    occ[:, :32] = True  # left half blocked
    poses = sample_free_pose(occ, rng, clearance=0.0, n=2000)
    assert poses[:, 0].min() >= 0.0 and poses[:, 0].max() <= 1.0
    assert abs(poses[:, 1].mean()) < 0.05  # uniform over the free half
    with pytest.raises(ValueError, match="no free cell"):
        sample_free_pose(np.ones((64, 64), bool), rng)
