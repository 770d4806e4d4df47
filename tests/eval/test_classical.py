"""The classical baseline recovers known poses; its branch and bound finds the exhaustive optimum."""

import numpy as np
import pytest
from diffnav_eval.classical import MatcherConfig, ScanMatcher
from diffnav_eval.scenes import asymmetric_room

from diffnav.metrics import localization_ok
from diffnav.sim.lidar import add_range_noise, raycast
from diffnav.sim.scenario import sample_free_pose
from diffnav.sim.worlds import rasterize, sample_world


def test_recovers_pose_on_hand_built_asymmetric_map():
    scene = asymmetric_room()
    matcher = ScanMatcher(scene.occupancy)
    for pose in (scene.pose, np.array([0.45, -0.05, 2.3]), np.array([-0.55, 0.55, -1.1])):
        result = matcher.match(raycast(scene.occupancy, pose))
        assert localization_ok(result.pose, pose, 0.01), (pose, result.pose)  # half the paper's 2%


@pytest.mark.parametrize("kind", ["circles", "rects", "both"])
def test_recovers_pose_on_random_scenes_with_noise(kind):
    rng = np.random.default_rng({"circles": 1, "rects": 2, "both": 3}[kind])
    for _ in range(2):
        occ = rasterize(sample_world(kind, rng))
        pose = sample_free_pose(occ, rng)
        result = ScanMatcher(occ).match(add_range_noise(raycast(occ, pose), rng))
        assert localization_ok(result.pose, pose, 0.02), (kind, pose, result.pose)


def test_branch_and_bound_finds_the_exhaustive_optimum():
    config = MatcherConfig(search_upsample=1, num_headings=16, levels=3, num_refine=1, keep_margin=0.0)
    rng = np.random.default_rng(7)
    occ = rasterize(sample_world("both", rng))
    matcher = ScanMatcher(occ, config)
    for _ in range(2):
        scan = add_range_noise(raycast(occ, sample_free_pose(occ, rng)), rng)
        bnb, full = matcher.match(scan), matcher.match(scan, exhaustive=True)
        assert bnb.nodes_scored < full.nodes_scored / 4
        # Both searches return the grid leaves of least cost; the refined answers then agree.
        np.testing.assert_allclose(bnb.pose, full.pose, atol=1e-9)


def test_ambiguous_scan_yields_every_mode_as_a_candidate():
    from diffnav_eval.scenes import square_room, within_tolerance

    scene = square_room()
    result = ScanMatcher(scene.occupancy).match(raycast(scene.occupancy, scene.pose))
    near = within_tolerance(result.candidates[:4], scene.modes, 0.02)  # (M, 4)
    assert near.any(axis=1).all()
    np.testing.assert_allclose(result.candidate_costs[:4], result.candidate_costs[0], atol=1e-6)


@pytest.mark.parametrize(
    "scan, message",
    [
        (np.full(64, np.inf), "no hits"),
        (np.r_[np.full(63, 0.5), np.nan], "NaN"),
        (np.r_[np.full(63, 0.5), -0.1], ">= 0"),
        (np.full(10, 0.5), "ray angles"),
    ],
)
def test_bad_scans_raise_clear_errors(scan, message):
    matcher = ScanMatcher(asymmetric_room().occupancy)
    with pytest.raises(ValueError, match=message):
        matcher.match(scan)


def test_bad_raster_raises():
    with pytest.raises(ValueError, match="square"):
        ScanMatcher(np.zeros((64, 32), bool))
