"""Raster collision check against exact segment-box geometry; KDE selection against scipy densities."""

import numpy as np
import pytest
from scipy import stats

from diffnav.diffusion.selection import (
    KDE_BANDWIDTH_HEADING,
    KDE_BANDWIDTH_XY,
    kde_select,
    path_collides_raster,
)

CELL = 2.0 / 64


def segment_hits_boxes(p0, p1, lo, hi):
    """Exact: does segment p0-p1 meet any closed box [lo, hi]? Separating axes: x, y, the segment's normal."""
    overlap = (np.minimum(p0, p1) <= hi).all(-1) & (np.maximum(p0, p1) >= lo).all(-1)  # (B,)
    d = p1 - p0
    corners = np.stack([lo, hi, np.stack([lo[:, 0], hi[:, 1]], -1), np.stack([hi[:, 0], lo[:, 1]], -1)], 1)
    side = d[0] * (corners[..., 1] - p0[1]) - d[1] * (corners[..., 0] - p0[0])  # (B, 4)
    straddles = (side.min(-1) <= 0) & (side.max(-1) >= 0)
    return bool(np.any(overlap & straddles))


def brute_force(paths, occ, shrink):
    """Per path, per segment: exact intersection with occupied cells shrunk by `shrink` on each side."""
    rows, cols = np.nonzero(occ)
    lo = np.stack([-1 + cols * CELL, -1 + rows * CELL], -1) + shrink
    hi = lo + CELL - 2 * shrink
    out = []
    for path in paths:
        xy = path[:, :2]
        out.append(any(segment_hits_boxes(a, b, lo, hi) for a, b in zip(xy[:-1], xy[1:], strict=True)))
    return np.array(out)


def random_scene(rng, num_paths=60):
    occ = rng.random((64, 64)) < 0.02  # scattered single cells: many near-misses and corner cuts
    occ[rng.integers(0, 60) : rng.integers(0, 64), 30:34] = True
    steps = rng.normal(0, 0.06, (num_paths, 31, 2))
    start = rng.uniform(-1.2, 1.2, (num_paths, 1, 2))  # some paths start or run outside the map
    xy = np.concatenate([start, start + np.cumsum(steps, 1)], 1)
    return np.concatenate([xy, rng.uniform(-np.pi, np.pi, (num_paths, 32, 1))], -1), occ


def test_raster_check_matches_exact_geometry():
    """Sound (never reports a hit the exact geometry lacks) and complete for any path that enters
    a cell's core (the cell shrunk by a quarter cell), which half-cell sampling cannot miss."""
    rng = np.random.default_rng(0)
    mine, exact, core = [], [], []
    for _ in range(4):
        paths, occ = random_scene(rng)
        mine.append(path_collides_raster(paths, occ))
        exact.append(brute_force(paths, occ, 0.0))
        core.append(brute_force(paths, occ, CELL / 4 + 1e-9))
    mine, exact, core = map(np.concatenate, (mine, exact, core))
    assert np.all(mine <= exact) and np.all(core <= mine)
    assert core.mean() > 0.2 and exact.mean() < 0.95  # both outcomes are exercised


def test_raster_check_hand_cases():
    occ = np.zeros((64, 64), dtype=np.uint8)
    occ[32, 40] = 1  # cell covering x in [0.25, 0.28125), y in [0, 0.03125)
    cy = 0.5 * CELL
    through = [[0.0, cy, 0.0], [0.5, cy, 0.0]]  # jumps over the cell: only interpolation sees it
    beside = [[0.0, cy + CELL, 0.0], [0.5, cy + CELL, 0.0]]
    outside = [[1.1, 0.0, 0.0], [1.5, 0.5, 0.0]]
    on_cell = [[0.26, 0.01, 1.0]]
    nan = [[0.0, 0.0, 0.0], [np.nan, 0.0, 0.0]]
    got = [path_collides_raster(np.array([p]), occ)[0] for p in (through, beside, outside, nan)]
    assert got == [True, False, False, True]
    assert path_collides_raster(np.array([on_cell]), occ)[0]
    paths = np.array([through, beside])
    for dtype in (bool, np.float32, np.uint8):
        np.testing.assert_array_equal(path_collides_raster(paths, occ.astype(dtype)), [True, False])
    # A segment crossing the whole map from far outside still sees the cell.
    assert path_collides_raster(np.array([[[-50.0, cy, 0.0], [50.0, cy, 0.0]]]), occ)[0]


def test_raster_check_bad_input():
    with pytest.raises(ValueError):
        path_collides_raster(np.zeros((4, 3)), np.zeros((64, 64)))
    with pytest.raises(ValueError):
        path_collides_raster(np.zeros((1, 4, 3)), np.zeros((2, 64, 64)))


def kde_reference(poses, centers):
    """Sum of independent 4-D normal pdfs over the kernel centers (features x, y, cos, sin)."""
    feats = np.stack([poses[:, 0], poses[:, 1], np.cos(poses[:, 2]), np.sin(poses[:, 2])], 1)
    cov = np.diag([KDE_BANDWIDTH_XY**2] * 2 + [KDE_BANDWIDTH_HEADING**2] * 2)
    return np.mean([stats.multivariate_normal(f, cov).pdf(feats) for f in feats[centers]], axis=0)


def clusters(rng):
    a = np.array([0.3, -0.4, 3.1]) + rng.normal(0, [0.01, 0.01, 0.03], (30, 3))  # straddles the seam
    b = np.array([-0.5, 0.5, 0.0]) + rng.normal(0, [0.01, 0.01, 0.03], (20, 3))
    c = rng.uniform(-1, 1, (14, 3)) * [1, 1, np.pi]
    poses = np.concatenate([c[:7], b, a, c[7:]])
    poses[:, 2] = np.angle(np.exp(1j * poses[:, 2]))
    return poses, np.arange(27, 57), np.arange(7, 27)


def test_kde_picks_densest_cluster_and_matches_reference_density():
    poses, in_a, in_b = clusters(np.random.default_rng(0))
    index, density = kde_select(poses, np.ones(len(poses), bool))
    assert index in in_a
    np.testing.assert_allclose(density, kde_reference(poses, np.ones(len(poses), bool)), rtol=1e-9)
    valid = np.ones(len(poses), bool)
    valid[in_a] = False  # rejected samples (e.g. colliding paths) neither win nor support others
    index, density = kde_select(poses, valid)
    assert index in in_b
    np.testing.assert_allclose(density, kde_reference(poses, valid), rtol=1e-9)
    assert kde_select(poses, np.zeros(len(poses), bool))[0] in in_a  # none valid: all samples count


def test_kde_heading_distinguishes_clusters():
    base = np.tile([0.1, 0.2, 0.0], (10, 1)) + np.random.default_rng(1).normal(0, 0.005, (10, 3))
    flipped = base[:6] + [0.0, 0.0, np.pi]  # same positions, opposite heading: a separate hypothesis
    flipped[:, 2] = np.angle(np.exp(1j * flipped[:, 2]))
    poses = np.concatenate([flipped, base])
    index, density = kde_select(poses)
    # Each group only supports itself: 6 against 10 kernels (16 each if heading were ignored).
    assert index >= 6 and density[:6].max() < 0.7 * density[6:].min()


def test_kde_degenerate_cases():
    same = np.tile([0.2, -0.1, 1.0], (8, 1))
    index, density = kde_select(same, np.ones(8, bool))
    assert index == 0 and np.all(np.isfinite(density)) and np.ptp(density) == 0
    two = np.array([[0.0, 0.0, 0.0], [0.5, 0.5, 1.0]])  # fewer samples than dimensions
    index, density = kde_select(two, np.array([False, True]))
    assert index == 1 and density[1] > density[0]
    with_nan = np.array([[np.nan, 0.0, 0.0], [0.1, 0.1, 0.1], [0.1, 0.1, 0.1]])
    index, density = kde_select(with_nan)
    assert index == 1 and density[0] == 0.0
    with pytest.raises(ValueError):
        kde_select(np.full((3, 3), np.nan))
    with pytest.raises(ValueError):
        kde_select(np.zeros((0, 3)))
    with pytest.raises(ValueError):
        kde_select(np.zeros((4, 3)), np.ones(3, bool))


def test_scan_select_takes_the_lowest_valid_cost():
    from diffnav.diffusion.selection import scan_select

    costs = np.array([3.0, 0.5, 1.0, 0.2])
    assert scan_select(costs) == 3
    assert scan_select(costs, valid=np.array([True, True, True, False])) == 1
    # No valid sample: the lowest cost of all; non-finite costs lose to any finite one.
    assert scan_select(costs, valid=np.zeros(4, bool)) == 3
    assert scan_select(np.array([np.inf, np.nan, 7.0])) == 2
    with pytest.raises(ValueError, match="finite"):
        scan_select(np.array([np.inf, np.nan]))
    with pytest.raises(ValueError, match="shape"):
        scan_select(costs, valid=np.ones(3, bool))


def test_single_pose_paths_outside_the_map_are_free_without_warnings():
    occ = np.zeros((64, 64), bool)
    occ[10, 10] = True
    paths = np.array([[[1.5, 0.0, 0.0]], [[-1 + 10.5 * CELL, -1 + 10.5 * CELL, 0.0]], [[0.0, -3.0, 1.0]]])
    with np.errstate(all="raise"):
        assert path_collides_raster(paths, occ).tolist() == [False, True, False]


def test_usable_paths_reject_collisions_and_jumps():
    from diffnav.diffusion.selection import usable_paths

    occ = np.zeros((64, 64), bool)
    occ[30:34, 30:34] = True  # a block around the origin
    t = np.linspace(0.0, 1.0, 32)[:, None]
    straight = np.concatenate(
        [np.stack([-0.8 + 1.6 * t[:, 0], -0.6 + 0 * t[:, 0]], -1), np.zeros((32, 1))], 1
    )
    through = straight.copy()
    through[:, 1] = 0.0  # crosses the block
    jumped = straight.copy()
    jumped[0, :2] = [0.5, 0.8]  # its start is elsewhere
    paths = np.stack([straight, through, jumped])
    assert usable_paths(paths, occ).tolist() == [True, False, False]


def test_shortest_agreeing_takes_the_shortest_path_from_the_chosen_start():
    from diffnav.diffusion.selection import shortest_agreeing

    t = np.linspace(0.0, 1.0, 32)[:, None]
    straight = np.concatenate([-0.5 + t, -0.5 + 0 * t, np.zeros((32, 1))], axis=1)  # (32, 3), length 1
    detour = straight.copy()
    detour[:, 1] += 0.3 * np.sin(np.pi * t[:, 0])  # same ends, longer
    nearby = detour.copy()
    nearby[0, :2] += 0.01  # starts within 1% of the map (0.02): the same start
    elsewhere = straight.copy()
    elsewhere[:, 1] += 0.5  # a shorter-or-equal path from another start must not win
    paths = np.stack([detour, nearby, elsewhere, straight])
    valid = np.array([True, True, True, False])  # the straight one from the same start is unusable
    assert shortest_agreeing(paths, valid, 0) in (0, 1)
    lengths = [np.linalg.norm(np.diff(p[:, :2], axis=0), axis=1).sum() for p in paths[:2]]
    assert shortest_agreeing(paths, valid, 0) == int(np.argmin(lengths))
    valid[3] = True
    assert shortest_agreeing(paths, valid, 0) == 3 and shortest_agreeing(paths, valid, 1) == 3
    assert shortest_agreeing(paths, np.array([False, True, True, True]), 0) == 0  # not valid: kept
    assert shortest_agreeing(paths[:, :1], valid, 2) == 2  # single poses: nothing to shorten


def test_usable_paths_check_collisions_of_the_jump_free_paths_only_with_the_same_answer():
    from diffnav.diffusion.selection import usable_paths
    from diffnav.metrics import has_jump

    rng = np.random.default_rng(3)
    for _ in range(3):
        paths, occ = random_scene(rng)
        paths[::3, 5, :2] += 0.7  # a teleport in every third path
        expected = ~path_collides_raster(paths, occ) & ~has_jump(paths)
        assert 0 < expected.sum() < len(paths)
        np.testing.assert_array_equal(usable_paths(paths, occ), expected)
    everyone_jumps = paths[::3]
    assert not usable_paths(everyone_jumps, occ).any()  # nothing left to check for collisions


def test_raster_check_gives_a_path_the_same_answer_alone_and_in_any_batch():
    """A batch with one long segment is checked segment by segment, a lone path on a dense grid:
    both layouts sample the same points, so a path's answer never depends on its batch."""
    rng = np.random.default_rng(5)
    paths, occ = random_scene(rng, num_paths=40)
    paths[0, 3, :2] = [-0.9, 0.9]  # one long segment: the batch takes the ragged layout
    together = path_collides_raster(paths, occ)
    alone = np.array([path_collides_raster(p[None], occ)[0] for p in paths])
    np.testing.assert_array_equal(together, alone)
    assert 0 < together.sum() < len(paths)
