"""Real maps: the full-resolution square agrees with MapFrame, and poses land in known free space."""

import numpy as np
import pytest
from diffnav_eval.cli import DEFAULT_MAPS_DIR
from diffnav_eval.real_maps import POSE_CLEARANCE, load_real_map, sample_poses
from scipy.spatial import cKDTree

MAPS = sorted(DEFAULT_MAPS_DIR.glob("*.yaml"))


@pytest.mark.parametrize("yaml_path", [MAPS[0], MAPS[-1]], ids=lambda p: p.stem)
def test_fine_square_matches_the_map_frame(yaml_path):
    real = load_real_map(yaml_path)
    occ, side = real.occ_map, real.fine.shape[0]
    rng = np.random.default_rng(0)
    rows, cols = rng.integers(0, occ.height, 2000), rng.integers(0, occ.width, 2000)
    metric = np.stack(  # cell centers in the map frame, meters
        [occ.origin_x + (cols + 0.5) * occ.resolution, occ.origin_y + (rows + 0.5) * occ.resolution], axis=1
    )
    norm = real.frame.to_norm(metric)
    fi = np.floor((norm[:, 1] + 1.0) / 2.0 * side).astype(int)
    fj = np.floor((norm[:, 0] + 1.0) / 2.0 * side).astype(int)
    np.testing.assert_array_equal(real.fine[fi, fj], occ.grid[rows, cols])
    assert real.fine.sum() == 4 * occ.grid.sum()  # every cell split 2 x 2, nothing lost to the padding


def test_sampled_poses_keep_clearance_in_known_free_space():
    real = load_real_map(MAPS[0])
    poses = sample_poses(real, 50, np.random.default_rng(1))
    side = real.fine.shape[0]
    obstacles = (np.argwhere(real.fine)[:, ::-1] + 0.5) * (2.0 / side) - 1.0  # (K, 2) cell centers, x y
    nearest, _ = cKDTree(obstacles).query(poses[:, :2])
    half_cell = 1.0 / side
    assert (nearest - np.sqrt(2.0) * half_cell > POSE_CLEARANCE).all()  # to the obstacle cell's area
    assert np.all(np.abs(poses[:, 2]) <= np.pi)


def _indoor_scene(seed: int, resolution: float, size: tuple[float, float], rays: int, range_max: float):
    from diffnav.sim.indoor import free_poses, sample_indoor
    from diffnav.sim.lidar import lidar_returns, raycast_metric

    rng = np.random.default_rng(seed)
    indoor = sample_indoor(rng, resolution=resolution, size=size)
    pose = free_poses(indoor, 1, rng, clearance=0.3)[0]
    angles = np.arange(rays) * 2 * np.pi / rays
    ranges = lidar_returns(raycast_metric(indoor.occ_map, pose[None], angles), rng, range_max, 0.02)[0]
    return indoor, pose, angles, ranges


@pytest.mark.parametrize("seed", range(3))
def test_native_branch_and_bound_finds_the_exhaustive_optimum(seed):
    from diffnav_eval.classical import NativeScanMatcher

    indoor, pose, angles, ranges = _indoor_scene(seed, 0.1, (9.0, 7.0), 16, 5.0)
    matcher = NativeScanMatcher(indoor.occ_map, free=indoor.known)
    fast = matcher.match(ranges, angles, 5.0)
    slow = matcher.match(ranges, angles, 5.0, exhaustive=True)
    assert fast.score == pytest.approx(slow.score, abs=1e-6)
    assert fast.nodes_scored < slow.nodes_scored / 4  # the bounds prune most of the grid
    window = (pose, 1.0, 0.3)  # a local search around the truth finds the best pose in that window
    local = matcher.match(ranges, angles, 5.0, window=window)
    local_slow = matcher.match(ranges, angles, 5.0, window=window, exhaustive=True)
    assert local.score == pytest.approx(local_slow.score, abs=1e-6)
    assert np.all(np.abs(local.pose[:2] - pose[:2]) <= 1.0 + 0.1)
    # Seeds (a right guess, and wrong ones) change the search's order, never its optimum.
    rng = np.random.default_rng(seed)
    for seeds in (pose[None], pose + rng.normal(0.0, [2.0, 2.0, 1.0], size=(5, 3))):
        seeded = matcher.match(ranges, angles, 5.0, seeds=seeds)
        assert seeded.score == pytest.approx(slow.score, abs=1e-6)


def test_native_matcher_recovers_poses_at_full_resolution():
    from diffnav_eval.classical import NativeScanMatcher

    for seed in (10, 11):
        indoor, pose, angles, ranges = _indoor_scene(seed, 0.05, (16.0, 12.0), 64, 12.0)
        found = NativeScanMatcher(indoor.occ_map, free=indoor.known).match(ranges, angles, 12.0).pose
        assert np.hypot(*(found[:2] - pose[:2])) < 0.1
        assert abs(np.angle(np.exp(1j * (found[2] - pose[2])))) < np.radians(2)
