"""Path geometry of replanning (diffnav.paths): re-anchoring, progress, arclength resampling."""

import numpy as np
import pytest

from diffnav.paths import arclength, project, reanchor, remaining, resample, straight
from diffnav.se2 import wrap_angle


def test_reanchor_moves_the_start_and_keeps_the_goal():
    path = np.column_stack([np.linspace(-0.5, 0.5, 32), np.zeros(32), np.full(32, 3.1)])
    warm = reanchor(path, np.array([-0.4, 0.1, -3.1]))
    np.testing.assert_allclose(warm[0], [-0.4, 0.1, -3.1], atol=1e-12)
    np.testing.assert_allclose(warm[-1], path[-1])
    # The heading shift goes the short way round (+0.083 rad, not -6.2), halved at the middle pose.
    mid = 0.5 * (warm[15] + warm[16])
    np.testing.assert_allclose(mid[:2], [0.0 + 0.05, 0.05], atol=1e-12)
    assert np.all(np.abs(warm[:, 2]) <= np.pi)
    assert abs(((warm[1, 2] - 3.1 + np.pi) % (2 * np.pi)) - np.pi) < 0.09
    # A stack of paths and starts (a replan group) re-anchors each path on its own start.
    paths = np.stack([path, path[::-1], 0.5 * path])  # (3, 32, 3)
    starts = np.array([[-0.4, 0.1, -3.1], [0.2, -0.3, 1.0], [0.0, 0.0, 3.0]])
    stacked = reanchor(paths, starts)
    for p, start, got in zip(paths, starts, stacked, strict=True):
        np.testing.assert_allclose(got, reanchor(p, start), atol=1e-12)
        np.testing.assert_allclose(got[0], start, atol=1e-12)


def _bent_path() -> np.ndarray:
    """An L: 1.0 along +x, then 0.5 along +y, 32 poses, headings along it, the goal heading 1.0."""
    s = np.concatenate([np.linspace(0.0, 1.0, 21), np.linspace(1.0, 1.5, 12)[1:]])  # the corner is a pose
    x, y = np.minimum(s, 1.0), np.maximum(s - 1.0, 0.0)
    heading = np.where(s < 1.0, 0.0, np.pi / 2)  # the corner pose already turned
    heading[-1] = 1.0
    return np.column_stack([x, y, heading])


def test_arclength_and_projection_agree_with_hand_geometry():
    path = _bent_path()
    assert arclength(path)[-1] == pytest.approx(1.5, abs=1e-12)
    assert project(path, np.array([0.4, -0.3])) == pytest.approx(0.4, abs=1e-12)  # below the x leg
    assert project(path, np.array([1.3, 0.2])) == pytest.approx(1.2, abs=1e-12)  # right of the y leg
    assert project(path, np.array([-1.0, 0.0])) == 0.0  # before the start: clamped
    assert project(path, np.array([1.0, 5.0])) == pytest.approx(1.5, abs=1e-12)  # past the goal


@pytest.mark.parametrize("s_from", [0.0, 0.3, 0.99, 1.2, 1.5])
def test_resample_keeps_equal_spacing_on_the_path_and_the_goal(s_from):
    path = _bent_path()
    out = resample(path, s_from, 32)
    assert out.shape == (32, 3)
    steps = np.hypot(*np.diff(out[:, :2], axis=0).T)
    if s_from < 1.5:
        # equal arclength (chords shorter only across the corner)
        assert np.all(steps <= (1.5 - s_from) / 31 + 1e-12)
        assert np.sum(steps) == pytest.approx(1.5 - s_from, abs=(1.5 - s_from) / 31)
    np.testing.assert_allclose(out[-1], path[-1], atol=1e-12)  # ends on the goal, with its heading
    on_x_leg = (np.abs(out[:, 1]) < 1e-12) & (out[:, 0] <= 1.0)
    on_y_leg = np.abs(out[:, 0] - 1.0) < 1e-12
    assert np.all(on_x_leg | on_y_leg)  # every pose lies on the polyline
    if s_from < 1.5:  # (with nothing left: the goal pose repeated, its own heading)
        along = np.where(on_y_leg[:-1] & (out[:-1, 1] > 0), np.pi / 2, 0.0)  # the direction of each leg
        assert np.all(np.abs(wrap_angle(out[:-1, 2] - along)) < 1e-9)


def test_remaining_never_runs_back_over_what_was_driven():
    path = _bent_path()
    for driven in np.linspace(0.0, 1.5, 13):
        x, y = min(driven, 1.0), max(driven - 1.0, 0.0)
        robot = np.array([x + 0.02, y - 0.03, 0.0])  # a little off the path
        left = remaining(path, robot)
        s = arclength(path)
        # Every remaining pose projects at or beyond the robot's own progress.
        progress = project(path, robot)
        assert all(project(path, p) >= progress - 1e-9 for p in left)
        assert arclength(left)[-1] <= s[-1] - progress + 1e-9


def test_straight_runs_from_start_to_goal():
    line = straight(np.array([0.0, 0.0, 2.0]), np.array([0.3, 0.4, -1.0]), 8)
    np.testing.assert_allclose(line[:, :2], np.linspace([0.0, 0.0], [0.3, 0.4], 8), atol=1e-12)
    np.testing.assert_allclose(line[:-1, 2], np.arctan2(0.4, 0.3), atol=1e-12)
    assert line[-1, 2] == pytest.approx(-1.0)
    still = straight(np.array([0.1, 0.1, 0.0]), np.array([0.1, 0.1, 0.5]), 4)
    np.testing.assert_allclose(still, np.tile([0.1, 0.1, 0.5], (4, 1)))
