"""Bounded multi-resolution scan search (diffnav.scan_search): its scores against brute force, the
exhaustive optimum where the root is the finest level, the truth on indoor worlds, bounded work."""

import time

import numpy as np
import pytest
from scipy import ndimage
from scipy.spatial.distance import cdist

from diffnav.maps import OccupancyMap
from diffnav.metric_scan import MetricScanModel, metric_scan_points
from diffnav.scan_search import ScanSearch, SearchConfig, locate
from diffnav.sim.indoor import free_poses, sample_indoor
from diffnav.sim.lidar import lidar_returns, raycast_metric

ANGLES = np.arange(64) * 2 * np.pi / 64


def _boxes(rng, shape, count, size, resolution=0.05) -> OccupancyMap:
    grid = np.zeros(shape, bool)
    grid[0, :] = grid[-1, :] = grid[:, 0] = grid[:, -1] = True
    for _ in range(count):
        r, c = rng.integers(0, shape[0] - size), rng.integers(0, shape[1] - size)
        h, w = rng.integers(1, size, 2)
        grid[r : r + h, c : c + w] = True
    return OccupancyMap(grid, resolution, -1.3, 2.1)


def _clear_pose(occ, model, rng, clearance=0.2) -> np.ndarray:
    """A pose at a cell center at least `clearance` from every obstacle.  # (3,)"""
    rows, cols = np.nonzero(~occ.grid)
    centers = np.column_stack(
        [occ.origin_x + (cols + 0.5) * occ.resolution, occ.origin_y + (rows + 0.5) * occ.resolution]
    )
    ok = centers[model.field(centers) >= clearance]
    x, y = ok[rng.integers(len(ok))]
    return np.array([x, y, rng.uniform(-np.pi, np.pi)])


def test_level_scores_are_the_mean_endpoint_score_of_brute_force_pooled_distances():
    rng = np.random.default_rng(0)
    occ = _boxes(rng, (37, 53), 6, 8)
    search = ScanSearch.from_metric_model(MetricScanModel(occ))
    obstacles = np.argwhere(occ.grid) + 0.5  # (O, 2) row, col of obstacle cell centers
    r, a = rng.uniform(0.2, 2.5, 40), rng.uniform(-np.pi, np.pi, 40)
    for index in (0, 1, 2):
        level = search.levels[index]
        f = 2**index  # native cells per level cell (finest = the map's own 0.05 m)
        count = 64
        nodes = np.column_stack(
            [rng.integers(0, level.w, 50), rng.integers(0, level.h, 50), rng.integers(0, count, 50)]
        )
        got = level.score(nodes, r, a, count)
        want = np.empty(len(nodes))
        for i, (col, row, h) in enumerate(nodes):
            theta = h * 2 * np.pi / count - np.pi
            ex = (col + 0.5) * level.cell + r * np.cos(theta + a)  # meters from the map's corner
            ey = (row + 0.5) * level.cell + r * np.sin(theta + a)
            ec, er = np.floor(ex / level.cell).astype(int), np.floor(ey / level.cell).astype(int)
            values = []
            for cc, rr in zip(ec, er, strict=True):
                if not (0 <= cc < level.w and 0 <= rr < level.h):
                    values.append(0.0)  # off the map: no score
                    continue
                cells = np.argwhere(np.ones((f, f), bool)) + [rr * f, cc * f] + 0.5  # the block's cells
                cells = cells[(cells[:, 0] < occ.height) & (cells[:, 1] < occ.width)]
                gap = cdist(cells, obstacles).min() * occ.resolution - occ.resolution / 2
                d = 0.0 if occ.grid[tuple((cells - 0.5).astype(int).T)].any() else max(gap, 0.0)
                values.append(np.exp(-(d**2) / (2 * (search.config.sigma * level.cell) ** 2)))
            want[i] = np.mean(values)
        np.testing.assert_allclose(got, want, atol=2e-3)


def test_a_root_at_the_finest_level_is_the_exhaustive_optimum():
    """With room for every node at the finest level, the search's best score is the brute-force
    maximum over every robot cell and heading."""
    rng = np.random.default_rng(1)
    occ = _boxes(rng, (30, 34), 4, 6)
    model = MetricScanModel(occ)
    search = ScanSearch.from_metric_model(model, SearchConfig(root_nodes=10**7, beam=64))
    pose = _clear_pose(occ, model, rng)
    ranges = raycast_metric(occ, pose[None], ANGLES)[0]
    hit = np.isfinite(ranges)
    found = search.search(ranges[hit], ANGLES[hit])
    level = search.levels[0]
    count = int(np.ceil(2 * np.pi / min(0.12, level.cell / float(np.median(ranges[hit])))))
    # Every free cell no farther from an obstacle than the shortest return past the near_skip
    # share (+ the noise slack and a cell): where a robot can have taken this scan.
    gap = ndimage.distance_transform_edt(~occ.grid) * occ.resolution - occ.resolution / 2
    shortest = np.sort(ranges[hit])[int(search.config.near_skip * hit.sum())]
    rows, cols = np.nonzero(~occ.grid & (gap <= shortest + search.config.near_slack + occ.resolution))
    nodes = np.column_stack(
        [np.repeat(cols, count), np.repeat(rows, count), np.tile(np.arange(count), len(cols))]
    )
    brute = level.score(nodes, ranges[hit], ANGLES[hit], count).max()
    assert found.scores[0] == pytest.approx(brute, abs=1e-6)
    assert found.nodes == len(nodes) + 64  # and the beam scored again on every return


@pytest.mark.parametrize("seed", range(3))
def test_locate_finds_a_pose_as_good_as_the_truth_on_indoor_worlds(seed):
    """From no seeds (the whole map), and from wrong seeds: the best hypothesis costs no more
    than the refined true pose (a symmetric world may hold an equally good twin)."""
    rng = np.random.default_rng(100 + seed)
    indoor = sample_indoor(rng, resolution=0.05, size=(14.0, 10.0))
    model = MetricScanModel(indoor.occ_map)
    search = ScanSearch.from_metric_model(model)
    for pose in free_poses(indoor, 4, rng, clearance=0.3):
        ranges = lidar_returns(raycast_metric(indoor.occ_map, pose[None], ANGLES), rng, 12.0, 0.02)[0]
        points = metric_scan_points(ranges, ANGLES, 12.0)
        _, truth = model.refine(pose[None], points)
        wrong = pose + rng.normal(0.0, [3.0, 3.0, 1.5], size=(8, 3))
        for seeds in (None, wrong):
            poses, costs, whole = locate(model, search, points, seeds)
            assert whole and np.all(np.diff(costs) >= 0)
            assert costs[0] <= truth[0] + 0.3


def test_things_the_map_lacks_near_the_robot_do_not_hide_it():
    """A person-sized box 0.35 m from the robot, in the world but not in the posted map: its
    returns are the scan's shortest, and the truth is still found."""
    rng = np.random.default_rng(21)
    indoor = sample_indoor(rng, resolution=0.05, size=(14.0, 10.0))
    model = MetricScanModel(indoor.occ_map)
    search = ScanSearch.from_metric_model(model)
    origin = np.array([indoor.occ_map.origin_x, indoor.occ_map.origin_y])
    for pose in free_poses(indoor, 6, rng, clearance=1.0):
        world = indoor.occ_map.grid.copy()
        c, r = ((pose[:2] + [0.35, 0.0] - origin) / 0.05).astype(int)
        world[r - 3 : r + 3, c : c + 6] = True  # 0.3 m x 0.3 m, east of the robot
        seen = OccupancyMap(world, 0.05, *origin)
        ranges = lidar_returns(raycast_metric(seen, pose[None], ANGLES), rng, 12.0, 0.02)[0]
        points = metric_scan_points(ranges, ANGLES, 12.0)
        assert points.hit_range.min() < 0.45  # the box holds the shortest returns
        poses, _, _ = locate(model, search, points, retry=0.15)
        assert np.hypot(*(poses[0, :2] - pose[:2])) < 0.2
        assert abs(np.angle(np.exp(1j * (poses[0, 2] - pose[2])))) < 0.1


def test_seed_windows_alone_find_the_truth_near_a_seed():
    rng = np.random.default_rng(7)
    indoor = sample_indoor(rng, resolution=0.05, size=(14.0, 10.0))
    model = MetricScanModel(indoor.occ_map)
    search = ScanSearch.from_metric_model(model)
    pose = free_poses(indoor, 1, rng, clearance=0.3)[0]
    ranges = lidar_returns(raycast_metric(indoor.occ_map, pose[None], ANGLES), rng, 12.0, 0.02)[0]
    points = metric_scan_points(ranges, ANGLES, 12.0)
    seed = pose + [0.35, -0.3, 0.25]  # outside the refinement's reach alone? the window covers it
    found = search.search(
        points.hit_range, points.hit_angle, seed[None], False, points.free_range, points.free_angle
    )
    best = found.poses[0]
    assert np.hypot(*(best[:2] - pose[:2])) < 0.1 and abs(np.angle(np.exp(1j * (best[2] - pose[2])))) < 0.05
    assert found.nodes <= search.config.seed_nodes + len(search.levels) * search.config.beam * 12
    poses, _, whole = locate(model, search, points, seed[None], accept=0.05)
    assert not whole and np.hypot(*(poses[0, :2] - pose[:2])) < 0.05


@pytest.mark.parametrize("shape", [(2048, 2048), (8, 4096), (4096, 8)])
def test_the_work_is_bounded_on_large_and_thin_maps(shape):
    """0.02 m maps up to 41 m a side and 8-cell strips: every search scores at most budget() nodes,
    whatever the seeds, and stays well under a second."""
    rng = np.random.default_rng(2)
    occ = _boxes(rng, shape, 400 if min(shape) > 100 else 20, min(40, min(shape) - 1), resolution=0.02)
    surface = np.maximum(ndimage.distance_transform_edt(~occ.grid) * 0.02 - 0.01, 0.0)
    search = ScanSearch(surface, 0.02, (occ.origin_x, occ.origin_y), robot=~occ.grid)
    free = np.argwhere(~occ.grid)
    r, c = free[len(free) // 2]
    pose = np.array([occ.origin_x + (c + 0.5) * 0.02, occ.origin_y + (r + 0.5) * 0.02, 0.3])
    ranges = raycast_metric(occ, pose[None], ANGLES)[0]
    ranges = np.where(np.isfinite(ranges), ranges, 11.0)  # every ray a return: the most work
    seeds = pose + rng.normal(0.0, 2.0, size=(64, 3))
    t = time.perf_counter()
    found = search.search(ranges, ANGLES, seeds)
    seconds = time.perf_counter() - t
    assert 0 < found.nodes <= search.budget()
    assert seconds < 3.0  # ~0.1-0.3 s on the 2-core CI machine; generous for its load
    assert search.nbytes < 64 << 20


def test_too_few_returns_find_nothing():
    occ = _boxes(np.random.default_rng(3), (40, 40), 2, 5)
    search = ScanSearch.from_metric_model(MetricScanModel(occ))
    found = search.search(np.array([1.0, 2.0]), np.array([0.0, 1.0]))
    assert len(found.poses) == 0 and found.nodes == 0
    with pytest.raises(ValueError, match="seeds"):
        search.search(np.ones(10), np.linspace(0, 6, 10), None, whole=False)
