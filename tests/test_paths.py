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
    # A lone pose (the localizer's one-pose samples) is its start: the shift is not faded at all.
    lone = reanchor(
        np.array([[[0.1, 0.2, 3.0]], [[0.0, 0.0, 0.0]]]), np.array([[0.5, -0.5, -3.0], [0.1, 0.1, 0.2]])
    )
    np.testing.assert_allclose(lone[:, 0], [[0.5, -0.5, -3.0], [0.1, 0.1, 0.2]], atol=1e-12)


def _bent_path() -> np.ndarray:
    """An L: 1.0 along +x, then 0.5 along +y, 32 poses, the heading turning from 0 to 3.0 in arclength."""
    s = np.concatenate([np.linspace(0.0, 1.0, 21), np.linspace(1.0, 1.5, 12)[1:]])  # the corner is a pose
    x, y = np.minimum(s, 1.0), np.maximum(s - 1.0, 0.0)
    return np.column_stack([x, y, wrap_angle(3.0 * s / 1.5)])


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
    assert np.all(steps <= (1.5 - s_from) / 31 + 1e-12)  # equal arclength (chords shorter across the corner)
    assert np.sum(steps) == pytest.approx(1.5 - s_from, abs=(1.5 - s_from) / 31 + 1e-12)
    np.testing.assert_allclose(out[-1], path[-1], atol=1e-12)  # ends on the goal, with its heading
    on_x_leg = (np.abs(out[:, 1]) < 1e-12) & (out[:, 0] <= 1.0)
    on_y_leg = np.abs(out[:, 0] - 1.0) < 1e-12
    assert np.all(on_x_leg | on_y_leg)  # every pose lies on the polyline
    # the heading is the path's own, 3.0 * s / 1.5 at arclength s (across the wrap at pi)
    s = np.where(on_x_leg, out[:, 0], 1.0 + out[:, 1])
    assert np.all(np.abs(wrap_angle(out[:, 2] - 2.0 * s)) < 1e-9)


def test_remaining_never_runs_back_over_what_was_driven():
    path = _bent_path()
    for driven in np.linspace(0.0, 1.5, 13):
        x, y = min(driven, 1.0), max(driven - 1.0, 0.0)
        robot = np.array([x + 0.02, y - 0.03, 0.0])  # a little off the path
        left = remaining(path, robot)
        progress = project(path, robot)
        # Every remaining pose projects at or beyond the robot's own progress.
        assert all(project(path, p) >= progress - 1e-9 for p in left)
        assert arclength(left)[-1] <= arclength(path)[-1] - progress + 1e-9


def test_straight_runs_from_start_to_goal_turning_the_short_way():
    line = straight(np.array([0.0, 0.0, 3.0]), np.array([0.3, 0.4, -3.0]), 8)
    np.testing.assert_allclose(line[:, :2], np.linspace([0.0, 0.0], [0.3, 0.4], 8), atol=1e-12)
    turn = wrap_angle(-3.0 - 3.0)  # +0.283 rad through pi, not -6
    np.testing.assert_allclose(wrap_angle(line[:, 2] - 3.0 - turn * np.linspace(0, 1, 8)), 0.0, atol=1e-12)
    assert line[-1, 2] == pytest.approx(-3.0)
