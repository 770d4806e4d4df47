"""Ambiguous scenes: every listed mode sees the same scan; mode counting on known sample sets."""

import numpy as np
import pytest
from diffnav_eval.scenes import ambiguous_scenes, mode_coverage, square_room

from diffnav.sim.lidar import raycast

TOL = 0.05  # 0.1 in x and y, 0.314 rad in phi


@pytest.mark.parametrize("scene", ambiguous_scenes(), ids=lambda s: s.name)
def test_every_mode_sees_the_true_scan(scene):
    scans = raycast(scene.occupancy, scene.modes)  # (M, 64)
    assert np.isfinite(scans).all()  # closed rooms: every ray hits a wall
    np.testing.assert_allclose(scans, np.broadcast_to(scans[0], scans.shape), atol=1e-9)
    np.testing.assert_allclose(scene.modes[0], scene.pose)
    # The modes are distinct poses, and a pose off every mode sees a different scan.
    assert len({tuple(np.round(m, 6)) for m in scene.modes}) == len(scene.modes)
    off = scene.pose + np.array([0.07, -0.05, 0.4])
    assert np.abs(raycast(scene.occupancy, off) - scans[0]).max() > 0.05


def test_mode_count_matches_the_symmetry():
    assert [len(s.modes) for s in ambiguous_scenes()] == [2, 3, 4, 2, 2, 1]


def test_mode_coverage_on_hand_made_samples():
    modes = square_room().modes  # (4, 3)
    rng = np.random.default_rng(0)
    near_0 = modes[0] + rng.uniform(-0.05, 0.05, (5, 3))  # within tolerance of mode 0
    near_2 = modes[2] + np.array([[0.09, -0.09, 0.3], [0.0, 0.0, -0.3]])  # at the edge of mode 2's tolerance
    wrapped = modes[3] + np.array([[0.0, 0.0, 0.1]])  # mode 3's heading is pi: +0.1 wraps to -pi + 0.1
    off = np.array([[0.0, 0.0, 0.0], modes[1] + [0.15, 0.0, 0.0], modes[1] + [0.0, 0.0, 0.5]])  # misses
    samples = np.concatenate([near_0, near_2, wrapped, off])  # (11, 3)
    cov = mode_coverage(samples, modes, TOL)
    assert cov["samples_per_mode"] == [5, 0, 2, 1]
    assert cov["modes_hit"] == 3 and cov["fraction_modes_hit"] == 0.75
    assert cov["fraction_samples_on_a_mode"] == pytest.approx(8 / 11)
    assert mode_coverage(np.zeros((0, 3)), modes, TOL)["fraction_modes_hit"] == 0.0
