"""Floorplans: axis-aligned walls inside the square, every room reachable, usable scenarios."""

import numpy as np
import pytest
from scipy import ndimage

from diffnav.sim.floorplan import OUTER, WALL, sample_floorplan
from diffnav.sim.worlds import rasterize, sample_world


@pytest.mark.parametrize("seed", range(6))
def test_floorplan_geometry_and_connectivity(seed):
    world = sample_world("floor", np.random.default_rng(seed))
    walls = world.rects[world.rects[:, 4] == 0.0]
    # Walls: thin axis-aligned boxes (one half-size equal to WALL / 2) inside the square.
    assert np.all(np.isclose(walls[:, 2:4].min(axis=1), WALL / 2))
    assert np.all(np.abs(walls[:, :2]) + walls[:, 2:4] <= OUTER + WALL / 2 + 1e-9)
    assert len(walls) >= 4 + 2 * 2  # outer walls plus at least two walls with a door each
    occ = rasterize(world)
    # The outer walls cover the raster's border cells: the building is closed.
    assert occ[[0, -1]].all() and occ[:, [0, -1]].all()
    labels, _ = ndimage.label(~occ)  # 4-connected free space
    sizes = np.bincount(labels.ravel())[1:]
    # Rooms and corridors form one region; only tiny pockets (furniture against a wall) may not.
    assert sizes.max() >= 0.97 * sizes.sum()


def test_floorplans_differ_and_are_reproducible():
    a = sample_floorplan(np.random.default_rng(3))
    b = sample_floorplan(np.random.default_rng(3))
    c = sample_floorplan(np.random.default_rng(4))
    np.testing.assert_array_equal(a.rects, b.rects)
    assert a.rects.shape != c.rects.shape or not np.allclose(a.rects, c.rects)
