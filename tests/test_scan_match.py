"""Native-resolution branch and bound: the exhaustive optimum (with windows and seeds), real poses."""

import numpy as np
import pytest

from diffnav.scan_match import NativeMatcherConfig, NativeScanMatcher
from diffnav.sim.indoor import free_poses, sample_indoor
from diffnav.sim.lidar import lidar_returns, raycast_metric


def _indoor_scene(seed: int, resolution: float, size: tuple[float, float], rays: int, range_max: float):
    rng = np.random.default_rng(seed)
    indoor = sample_indoor(rng, resolution=resolution, size=size)
    pose = free_poses(indoor, 1, rng, clearance=0.3)[0]
    angles = np.arange(rays) * 2 * np.pi / rays
    ranges = lidar_returns(raycast_metric(indoor.occ_map, pose[None], angles), rng, range_max, 0.02)[0]
    return indoor, pose, angles, ranges


@pytest.mark.parametrize("heading_levels", [0, 3, 5])
@pytest.mark.parametrize("seed", range(3))
def test_native_branch_and_bound_finds_the_exhaustive_optimum(seed, heading_levels):
    indoor, pose, angles, ranges = _indoor_scene(seed, 0.1, (9.0, 7.0), 16, 5.0)
    config = NativeMatcherConfig(heading_levels=heading_levels, dives=1)  # the bounds do the work
    matcher = NativeScanMatcher(indoor.occ_map, config, free=indoor.known)
    fast = matcher.match(ranges, angles, 5.0)
    slow = matcher.match(ranges, angles, 5.0, exhaustive=True)
    assert fast.score == pytest.approx(slow.score, abs=1e-6)
    assert fast.nodes_scored < slow.nodes_scored / 2  # the bounds prune, even from a poor incumbent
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
    for seed in (10, 11):
        indoor, pose, angles, ranges = _indoor_scene(seed, 0.05, (16.0, 12.0), 64, 12.0)
        found = NativeScanMatcher(indoor.occ_map, free=indoor.known).match(ranges, angles, 12.0).pose
        assert np.hypot(*(found[:2] - pose[:2])) < 0.1
        assert abs(np.angle(np.exp(1j * (found[2] - pose[2])))) < np.radians(2)


def test_seeded_match_returns_the_classical_answer_from_any_proposals():
    from diffnav.metric_scan import MetricScanModel
    from diffnav.scan_match import seeded_match

    indoor, pose, angles, ranges = _indoor_scene(12, 0.05, (14.0, 11.0), 64, 12.0)
    matcher = NativeScanMatcher(indoor.occ_map, free=indoor.known)
    model = MetricScanModel(indoor.occ_map)
    rng = np.random.default_rng(0)
    junk = free_poses(indoor, 30, rng, clearance=0.3)  # proposals anywhere
    for proposals in (junk, np.concatenate([junk, pose + rng.normal(0, [0.3, 0.3, 0.1], (5, 3))])):
        found, _ = seeded_match(matcher, model, proposals, ranges, angles, 12.0)
        assert np.hypot(*(found[:2] - pose[:2])) < 0.05
        assert abs(np.angle(np.exp(1j * (found[2] - pose[2])))) < np.radians(1.0)
