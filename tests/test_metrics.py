"""Success criteria against hand-made worlds with exactly known intrusions."""

import numpy as np
import pytest

from diffnav import metrics
from diffnav.constants import CELL
from diffnav.se2 import wrap_angle
from diffnav.sim.worlds import World


def line(a, b, n=32, phi=0.0):
    xy = np.linspace(a, b, n)
    return np.concatenate([xy, np.full((n, 1), phi)], axis=1)


CIRCLE = World(circles=[[0.0, 0.0, 0.2]])


def test_path_through_obstacle_collides():
    path = line([-0.5, 0.0], [0.5, 0.0])
    assert metrics.path_intrusion(CIRCLE, path) == pytest.approx(0.2, abs=1e-3)
    assert metrics.collides(CIRCLE, path)


@pytest.mark.parametrize("depth, expected", [(0.4 * CELL, False), (0.6 * CELL, True), (-0.1, False)])
def test_half_pixel_rule(depth, expected):
    path = line([-0.5, 0.2 - depth], [0.5, 0.2 - depth])  # grazes the circle's top by `depth`
    assert metrics.path_intrusion(CIRCLE, path) == pytest.approx(max(depth, 0.0), abs=CELL / 32)
    assert metrics.collides(CIRCLE, path) is expected


def test_intrusion_between_poses_is_found():
    wall = World(rects=[[0.0, 0.0, 0.02, 0.5, 0.0]])  # thin wall, poses on both sides only
    path = line([-0.3, 0.1], [0.3, 0.1], n=4)
    assert metrics.path_intrusion(wall, path) == pytest.approx(0.02, abs=CELL / 32)


def test_intrusion_matches_analytic_segment_distance():
    rng = np.random.default_rng(0)
    for _ in range(50):
        a, b = rng.uniform(-0.6, 0.6, (2, 2))
        t = np.clip(np.dot(-a, b - a) / np.dot(b - a, b - a), 0.0, 1.0)
        dist = np.linalg.norm(a + t * (b - a))  # closest approach to the circle's center
        got = metrics.path_intrusion(CIRCLE, line(a, b, n=2))
        assert got == pytest.approx(max(0.0, 0.2 - dist), abs=CELL / 32)


def test_nonfinite_path_intrudes_infinitely():
    path = line([-0.5, 0.5], [0.5, 0.5])
    path[3, 0] = np.nan
    assert metrics.path_intrusion(CIRCLE, path) == np.inf and metrics.collides(CIRCLE, path)


@pytest.mark.parametrize("axis", [0, 1, 2])
def test_localization_tolerance_per_axis(axis):
    true = np.array([0.1, -0.2, 3.1])  # heading next to the seam: the 3% error crosses it
    scale = [metrics.MAP_WIDTH, metrics.MAP_WIDTH, 2 * np.pi][axis]
    est = true.copy()
    est[axis] += 0.03 * scale
    est[2] = wrap_angle(est[2])
    assert not metrics.localization_ok(est, true, 0.02)
    assert metrics.localization_ok(est, true, 0.05)
    assert metrics.localization_ok(true, true, 0.02)


def test_localization_is_batched():
    true = np.zeros((4, 3))
    est = np.array([[0.03, 0, 0], [0.05, 0, 0], [0, 0, -0.1], [0, 0, np.pi]])
    np.testing.assert_array_equal(metrics.localization_ok(est, true, 0.02), [True, False, True, False])
    with pytest.raises(ValueError):
        metrics.localization_ok(est, true, 0.0)


def test_well_formed():
    good = line([-0.8, -0.8], [0.8, 0.6])
    assert metrics.well_formed(good)
    assert metrics.well_formed(line([0.1, 0.1], [0.11, 0.1]))  # almost no motion is still a path
    jump = good.copy()
    jump[10:, :2] += 0.3  # one teleport
    assert not metrics.well_formed(jump)
    nan = good.copy()
    nan[5, 2] = np.inf
    assert not metrics.well_formed(nan)
    assert not metrics.well_formed(line([0.5, 0.0], [1.2, 0.0]))  # leaves the map


def test_has_jump_is_batched_and_matches_a_loop():
    rng = np.random.default_rng(4)
    paths = np.stack([line([-0.8, -0.8], [0.8, 0.6]) for _ in range(50)])  # (50, N, 3)
    paths[:, :, :2] += rng.normal(0.0, 0.004, paths[:, :, :2].shape)
    first = rng.random(50) < 0.5
    paths[first, 0, :2] -= rng.uniform(0.25, 0.4, (first.sum(), 2))  # the start behind, apart from the rest
    expected = []
    for p in paths:  # the rule written out: the longest step against max(3 * mean step, 2 pixels)
        steps = [np.hypot(*(b[:2] - a[:2])) for a, b in zip(p[:-1], p[1:], strict=True)]
        expected.append(max(steps) > max(3.0 * np.mean(steps), 2 * 2.0 / 64))
    np.testing.assert_array_equal(metrics.has_jump(paths), expected)
    assert np.array(expected)[first].all() and not np.array(expected)[~first].any()
    assert metrics.has_jump(paths[:, :1]).tolist() == [False] * 50  # one pose: nothing to jump


def test_reaches_goal_and_length():
    path = line([-0.5, -0.5], [0.5, 0.25])
    assert metrics.path_length(path) == pytest.approx(np.hypot(1.0, 0.75))
    assert metrics.reaches_goal(path, np.array([0.53, 0.22, 1.0]))
    assert not metrics.reaches_goal(path, np.array([0.55, 0.25, 0.0]))
    assert metrics.reaches_goal(path, np.array([0.55, 0.25, 0.0]), tol=0.05)


def test_plan_success_combines_criteria():
    start, goal = np.array([-0.6, 0.0, 0.0]), np.array([0.6, 0.0, 0.0])
    around = np.concatenate([line([-0.6, 0.0], [0.0, 0.4], 16), line([0.0, 0.4], [0.6, 0.0], 16)])
    assert metrics.plan_success(CIRCLE, around, start, goal, 0.02)
    outcome = metrics.evaluate_plan(CIRCLE, line([-0.6, 0.0], [0.6, 0.0]), start, goal, 0.02)
    assert outcome.well_formed and outcome.reaches_goal and outcome.localized
    assert not outcome.collision_free and not outcome.success
    off = around.copy()
    off[0, 1] += 0.03 * metrics.MAP_WIDTH  # start estimate 3% off in y
    assert not metrics.plan_success(CIRCLE, off, start, goal, 0.02)
    assert metrics.plan_success(CIRCLE, off, start, goal, 0.05)


def test_bad_paths_raise():
    with pytest.raises(ValueError):
        metrics.path_intrusion(CIRCLE, np.zeros((4, 2)))
    with pytest.raises(ValueError):
        metrics.well_formed(np.zeros((0, 3)))
