"""Expert paths: collision-free against the exact geometry, pinned ends, headings as in the paper."""

from collections import Counter

import numpy as np
import pytest

from diffnav.constants import CELL, HORIZON
from diffnav.se2 import wrap_angle
from diffnav.sim.expert import densify, plan_expert
from diffnav.sim.scenario import sample_scenario
from diffnav.sim.worlds import World, rasterize


def _scenarios(kind: str, seed: int, count: int) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(10 * count):
        scenario = sample_scenario(kind, rng)
        if scenario is not None:
            out.append(scenario)
        if len(out) == count:
            return out
    raise AssertionError(f"{kind}: fewer than {count} valid scenarios in {10 * count} attempts")


@pytest.mark.parametrize("kind", ["circles", "rects", "both", "floor"])
@pytest.mark.parametrize("seed", [0, 1])
def test_expert_paths_are_valid(kind, seed):
    for s in _scenarios(kind, seed, 3):
        path = s.path
        assert path.shape == (HORIZON, 3)
        np.testing.assert_array_equal(path[0], s.start)
        np.testing.assert_allclose(path[-1, :2], s.goal[:2], atol=1e-12)
        # Straight segments between the poses (how evaluation checks paths), sampled finely.
        points = densify(path[:, :2], CELL / 16)
        assert s.world.signed_distance(points).min() >= -CELL / 2
        assert np.abs(points).max() <= 1.0
        steps = np.hypot(*np.diff(path[:, :2], axis=0).T)
        assert steps.max() <= 1.05 * steps.mean() and steps.min() >= 0.9 * steps.mean()
        # Heading: linear in arclength, the shortest way round, ending on the path's tangent.
        turns = wrap_angle(np.diff(path[:, 2]))
        np.testing.assert_allclose(turns, turns.mean(), atol=1e-6)
        assert abs(turns.sum()) <= np.pi + 1e-9
        chord = np.arctan2(*(path[-1, :2] - path[-2, :2])[::-1])
        assert abs(wrap_angle(path[-1, 2] - chord)) < 0.2
        assert s.goal[2] == path[-1, 2]


@pytest.mark.parametrize(
    "start_phi, turn", [(np.pi / 2, -np.pi / 2), (np.pi - 0.1, -(np.pi - 0.1)), (-np.pi + 0.1, np.pi - 0.1)]
)
def test_straight_path_headings_turn_the_short_way(start_phi, turn):
    world = World()
    path = plan_expert(rasterize(world), world, np.array([-0.5, 0.2, start_phi]), np.array([0.5, 0.2, 2.0]))
    np.testing.assert_allclose(path[:, 1], 0.2, atol=1e-9)  # nothing to avoid: a straight line
    np.testing.assert_allclose(path[:, 0], np.linspace(-0.5, 0.5, HORIZON), atol=1e-6)
    np.testing.assert_allclose(path[-1, 2], 0.0, atol=1e-9)  # the tangent, not the goal's own heading
    expected = wrap_angle(start_phi + turn * np.linspace(0, 1, HORIZON))
    np.testing.assert_allclose(wrap_angle(path[:, 2] - expected), 0.0, atol=1e-6)


def test_discards_are_counted():
    discards = Counter()
    occ = np.zeros((64, 64), bool)
    occ[40:50, 40] = occ[40:50, 50] = occ[40, 40:51] = occ[49, 40:51] = True  # a closed box around the goal
    world = World(rects=[[0.0, 0.0, 0.001, 0.001, 0.0]])
    assert (
        plan_expert(occ, world, np.array([-0.5, -0.5, 0.0]), np.array([0.42, 0.42, 0.0]), discards=discards)
        is None
    )
    assert discards == Counter({"no_grid_path": 1})
    # The raster is empty but the exact world is not: the check against the geometry must catch it.
    world = World(circles=[[0.0, 0.0, 0.2]])
    start, goal = np.array([-0.5, 0.0, 0.0]), np.array([0.5, 0.0, 0.0])
    assert plan_expert(np.zeros((64, 64), bool), world, start, goal, discards=discards) is None
    assert discards["collision"] == 1


def test_densify_spacing_and_ends():
    points = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 0.5]])
    dense = densify(points, 0.01)
    np.testing.assert_array_equal(dense[[0, -1]], points[[0, -1]])
    assert np.hypot(*np.diff(dense, axis=0).T).max() <= 0.01 + 1e-12
