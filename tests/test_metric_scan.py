"""The measurement model at a map's own resolution: the field's geometry, the cost, refinement."""

import numpy as np
import pytest
from scipy import ndimage

from diffnav.metric_scan import MetricField, MetricScanModel, metric_scan_points
from diffnav.sim.indoor import free_poses, sample_indoor
from diffnav.sim.lidar import lidar_returns, raycast_metric

ANGLES = np.arange(64) * 2 * np.pi / 64


@pytest.fixture(scope="module")
def indoor():
    return sample_indoor(np.random.default_rng(5), size=(15.0, 12.0))


def test_field_is_the_distance_to_cell_edges_at_cell_centers(indoor):
    m = indoor.occ_map
    field = MetricField(m)
    outside = ndimage.distance_transform_edt(~m.grid, sampling=m.resolution) - m.resolution / 2
    inside = ndimage.distance_transform_edt(m.grid, sampling=m.resolution) - m.resolution / 2
    truth = np.where(m.grid, -inside, outside)
    rng = np.random.default_rng(0)
    rows, cols = rng.integers(0, m.height, 3000), rng.integers(0, m.width, 3000)
    got = field(indoor.cell_centers(rows, cols))
    np.testing.assert_allclose(got, truth[rows, cols], atol=1e-5)
    # Between centers it is bilinear: the midpoint of two horizontal neighbours is their mean.
    mid = indoor.cell_centers(rows, np.minimum(cols, m.width - 2)) + [m.resolution / 2, 0]
    both = truth[rows, np.minimum(cols, m.width - 2)] + truth[rows, np.minimum(cols, m.width - 2) + 1]
    np.testing.assert_allclose(field(mid), both / 2, atol=1e-5)


@pytest.mark.parametrize("batched", [True, False])
def test_true_pose_costs_least_and_refinement_returns_to_it(indoor, batched):
    model = MetricScanModel(indoor.occ_map)
    rng = np.random.default_rng(1)
    for pose in free_poses(indoor, 4, rng, clearance=0.4):
        ranges = lidar_returns(raycast_metric(indoor.occ_map, pose[None], ANGLES), rng, 12.0, 0.02)[0]
        points = metric_scan_points(ranges, ANGLES, 12.0)
        off = pose + [0.15, -0.12, 0.05]
        assert model.cost(pose[None], points)[0] < model.cost(off[None], points)[0]
        refined, cost = model.refine(off[None], points, batched=batched)
        assert np.hypot(*(refined[0, :2] - pose[:2])) < 0.04
        assert abs(np.angle(np.exp(1j * (refined[0, 2] - pose[2])))) < np.radians(1.0)
        assert cost[0] <= model.cost(off[None], points)[0]
        proposals = np.stack([off, pose + [3.0, 2.0, 1.0], off + [0.05, 0.05, 0.0]])
        best, _ = model.best_refined(proposals, points, 2)
        assert np.hypot(*(best[:2] - pose[:2])) < 0.04


def test_rays_without_a_return_are_free_up_to_range_max():
    ranges = np.array([1.0, np.inf, 20.0, np.nan])
    points = metric_scan_points(ranges, np.array([0.0, 1.0, 2.0, 3.0]), range_max=12.0)
    np.testing.assert_array_equal(points.hit_range, [1.0])
    for angle in (1.0, 2.0, 3.0):  # the misses (inf, beyond range_max, NaN) are checked out to 12 m
        assert 12.0 - 0.2 - 1e-9 <= points.free_range[points.free_angle == angle].max() <= 12.0
    assert points.free_range[points.free_angle == 0.0].max() < 1.0 - 0.15 + 1e-9
