"""Worlds: the raster follows the cell-center rule, the signed distance is exact."""

import math

import numpy as np
import pytest

from diffnav.sim.worlds import KINDS, World, rasterize, sample_world


def _inside(world: World, x: float, y: float) -> bool:
    """Point-in-obstacle test written out primitive by primitive (independent of worlds.py)."""
    for cx, cy, r in world.circles:
        if (x - cx) ** 2 + (y - cy) ** 2 < r * r:
            return True
    for cx, cy, hw, hh, a in world.rects:
        u = math.cos(a) * (x - cx) + math.sin(a) * (y - cy)
        v = -math.sin(a) * (x - cx) + math.cos(a) * (y - cy)
        if abs(u) < hw and abs(v) < hh:
            return True
    return False


@pytest.mark.parametrize("seed", [0, 1, 2])
@pytest.mark.parametrize("kind", ["circles", "rects", "both"])
def test_rasterize_is_cell_center_rule(kind, seed):
    world = sample_world(kind, np.random.default_rng(seed))
    occ = rasterize(world, size=32)
    c = 2.0 / 32
    expected = np.array(
        [[_inside(world, -1 + (j + 0.5) * c, -1 + (i + 0.5) * c) for j in range(32)] for i in range(32)]
    )
    assert occ.shape == (32, 32) and occ.dtype == bool
    np.testing.assert_array_equal(occ, expected)


def test_raster_row_zero_is_bottom():
    world = World(circles=[[0.0, -0.9, 0.05]])  # near the bottom edge, y = -0.9
    occ = rasterize(world)
    rows = np.flatnonzero(occ.any(axis=1))
    assert rows.max() < 8 and occ[1:5].any()


def _boundary_points(world: World, n: int = 4000) -> np.ndarray:
    """Dense samples of every primitive's outline.  # (P, 2)"""
    t = np.linspace(0, 2 * np.pi, n, endpoint=False)
    pts = [np.stack([cx + r * np.cos(t), cy + r * np.sin(t)], -1) for cx, cy, r in world.circles]
    s = np.linspace(-1, 1, n // 4)
    for cx, cy, hw, hh, a in world.rects:
        local = np.concatenate(
            [
                np.stack([hw * s, -hh + 0 * s], -1),
                np.stack([hw * s, hh + 0 * s], -1),
                np.stack([-hw + 0 * s, hh * s], -1),
                np.stack([hw + 0 * s, hh * s], -1),
            ]
        )
        rot = np.array([[math.cos(a), -math.sin(a)], [math.sin(a), math.cos(a)]])
        pts.append(local @ rot.T + [cx, cy])
    return np.concatenate(pts)


@pytest.mark.parametrize("seed", [3, 4])
def test_signed_distance_outside_matches_boundary_and_sign(seed):
    rng = np.random.default_rng(seed)
    world = sample_world("both", rng)
    points = rng.uniform(-1, 1, size=(300, 2))
    sd = world.signed_distance(points)
    inside = np.array([_inside(world, x, y) for x, y in points])
    np.testing.assert_array_equal(sd < 0, inside)
    boundary = _boundary_points(world)
    nearest = np.linalg.norm(points[:, None] - boundary[None], axis=-1).min(axis=1)
    outside = ~inside
    # Dense outline samples over-estimate the true distance by at most their spacing.
    assert np.all(sd[outside] <= nearest[outside] + 1e-9)
    assert np.all(sd[outside] >= nearest[outside] - 2e-3)
    assert world.signed_distance(points.reshape(20, 15, 2)).shape == (20, 15)


def test_signed_distance_circle_depth_and_empty_world():
    world = World(circles=[[0.2, 0.1, 0.3]])
    np.testing.assert_allclose(world.signed_distance(np.array([[0.2, 0.1], [0.8, 0.1]])), [-0.3, 0.3])
    assert np.isinf(World().signed_distance(np.zeros((4, 2)))).all()


def test_sample_world_kinds():
    rng = np.random.default_rng(5)
    for kind in KINDS[:3]:
        world = sample_world(kind, rng)
        assert 5 <= len(world.circles) + len(world.rects) <= 15
    assert len(sample_world("circles", rng).rects) == 0
    assert len(sample_world("rects", rng).circles) == 0
    with pytest.raises(ValueError, match="unknown world kind"):
        sample_world("hexagons", rng)
