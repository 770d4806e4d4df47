"""Indoor worlds at metric scale: connected for a round robot, unknown outside, scans as a real LIDAR's."""

import io

import numpy as np
import pytest
from PIL import Image
from scipy import ndimage
from scipy.spatial import cKDTree

from diffnav.footprint import ClearanceMap
from diffnav.maps import from_map_server, from_occupancy_grid
from diffnav.sim.indoor import SIZE, UNKNOWN_BORDER, free_poses, sample_indoor
from diffnav.sim.lidar import lidar_returns, raycast_metric

RADIUS = 0.15


@pytest.mark.parametrize("seed", range(8))
def test_free_space_is_one_region_for_the_robot(seed):
    indoor = sample_indoor(np.random.default_rng(seed))
    m = indoor.occ_map
    assert SIZE[0] - 0.05 <= m.width * m.resolution <= SIZE[1] + 0.05
    assert SIZE[0] - 0.05 <= m.height * m.resolution <= SIZE[1] + 0.05
    # Every cell whose whole square keeps the robot's radius clear is reachable from every other.
    reachable = ClearanceMap(m).traversable(RADIUS) & indoor.known
    _, count = ndimage.label(reachable, structure=np.ones((3, 3)))
    assert count == 1
    # ... and those cells are most of the known free space (rooms are not walled off by clutter).
    assert reachable.sum() > 0.6 * indoor.free.sum()
    for x0, y0, x1, y1 in indoor.rooms:  # each room holds reachable cells
        c0, r0 = np.floor((np.array([x0, y0]) - [m.origin_x, m.origin_y]) / m.resolution).astype(int)
        c1, r1 = np.ceil((np.array([x1, y1]) - [m.origin_x, m.origin_y]) / m.resolution).astype(int)
        assert reachable[r0:r1, c0:c1].any()


def test_unknown_border_and_both_wire_forms():
    indoor = sample_indoor(np.random.default_rng(11))
    m, known = indoor.occ_map, indoor.known
    band = int(UNKNOWN_BORDER[0] / m.resolution) - 1
    assert not known[:band].any() and not known[-band:].any()  # unknown outside the walls
    assert not known[:, :band].any() and not known[:, -band:].any()
    assert not (m.grid & ~known).any()
    labels, _ = ndimage.label(~known)
    assert labels[0, 0] and (labels == labels[0, 0]).sum() == (~known).sum()  # one ring around the building
    data = indoor.occupancy_data()
    grid_form = from_occupancy_grid(m.width, m.height, m.resolution, m.origin_x, m.origin_y, data.ravel())
    assert grid_form.content_id() == m.content_id()
    png = io.BytesIO()
    Image.fromarray(indoor.map_server_image()).save(png, format="PNG")
    server_form = from_map_server(png.getvalue(), m.resolution, [m.origin_x, m.origin_y, 0.0])
    assert server_form.content_id() == m.content_id()
    assert (np.flipud(indoor.map_server_image()) == 205).sum() == (data == -1).sum()


def test_free_poses_are_free_and_known():
    indoor = sample_indoor(np.random.default_rng(2))
    poses = free_poses(indoor, 300, np.random.default_rng(0), clearance=0.3)
    clearance = ClearanceMap(indoor.occ_map)
    assert clearance.points_clear(poses[:, :2], 0.3).all()
    rows, cols = clearance.cell_of(poses[:, :2])
    assert indoor.known[rows, cols].all()
    # Independently: every obstacle cell's center is farther than 0.3 m plus half its diagonal.
    obstacles = indoor.cell_centers(*np.nonzero(indoor.occ_map.grid))
    nearest, _ = cKDTree(obstacles).query(poses[:, :2])
    assert nearest.min() >= 0.3 + indoor.occ_map.resolution / np.sqrt(2)


def test_metric_scans_agree_with_ray_marching():
    indoor = sample_indoor(np.random.default_rng(4), size=(14.0, 11.0))
    m = indoor.occ_map
    rng = np.random.default_rng(1)
    poses = free_poses(indoor, 12, rng, clearance=0.2)
    poses = np.concatenate([poses, [[m.origin_x - 1.0, m.origin_y + 3.0, 0.2]]])  # one robot off the map
    angles = np.linspace(0.0, 2 * np.pi, 64, endpoint=False)
    got = raycast_metric(m, poses, angles)  # (B, 64)
    step = m.resolution / 50
    t = np.arange(1, int(20.0 / step)) * step  # (T,)
    for pose, ranges in zip(poses, got, strict=True):
        theta = pose[2] + angles[:, None]  # (64, 1)
        x, y = pose[0] + t * np.cos(theta), pose[1] + t * np.sin(theta)  # (64, T)
        col = np.floor((x - m.origin_x) / m.resolution).astype(int)
        row = np.floor((y - m.origin_y) / m.resolution).astype(int)
        inside = (col >= 0) & (col < m.width) & (row >= 0) & (row < m.height)
        hit = np.zeros_like(inside)
        hit[inside] = m.grid[row[inside], col[inside]]
        first = np.where(hit.any(axis=1), t[hit.argmax(axis=1)], np.inf)  # (64,)
        finite = np.isfinite(first)
        np.testing.assert_array_equal(np.isfinite(ranges), finite)
        assert np.all(np.abs(ranges[finite] - first[finite]) <= step + 1e-9)
    assert np.isfinite(got[:-1]).all()  # a robot inside the closed building always hits a wall


def test_lidar_returns_like_a_real_scanner():
    rng = np.random.default_rng(0)
    exact = np.where(rng.random((400, 64)) < 0.1, np.inf, rng.uniform(0.2, 20.0, (400, 64)))
    out = lidar_returns(exact, rng, range_max=12.0, noise_std=0.02, drop_prob=0.05)
    assert not np.isfinite(out[~np.isfinite(exact)]).any()  # rays that hit nothing stay so
    assert not np.isfinite(out[exact > 12.1]).any()  # beyond range_max: no return
    near = np.isfinite(exact) & (exact < 11.9)
    dropped = ~np.isfinite(out[near])
    assert 0.04 < dropped.mean() < 0.06
    err = (out[near] - exact[near])[~dropped]
    assert abs(err.std() - 0.02) < 0.002 and abs(err.mean()) < 0.002
    clean = lidar_returns(exact, rng)
    np.testing.assert_array_equal(clean, exact)


def test_localizer_batches_are_what_the_engine_would_see():
    from diffnav.constants import NO_HIT_RANGE
    from diffnav.sim.indoor import localizer_batch
    from diffnav.train.data import LocalizerStream

    batch = localizer_batch(np.random.default_rng(3), maps=3, poses_per_map=5)
    reference = LocalizerStream("floor", 3, 5, np.random.default_rng(0)).next()
    assert {k: (v.shape, v.dtype) for k, v in batch.items()} == {
        k: (v.shape, v.dtype) for k, v in reference.items()
    }
    again = localizer_batch(np.random.default_rng(3), maps=3, poses_per_map=5)
    assert all(np.array_equal(batch[k], again[k]) for k in batch)  # reproducible from the generator
    occ, x0, scan = batch["occupancy"][:, 0] > 0.5, batch["x0"][:, 0], batch["scan"]
    assert np.all(np.abs(x0[:, :2]) < 1.0)
    hits = scan < NO_HIT_RANGE
    assert 0.5 < hits.mean() < 1.0  # range_max and dropped returns leave some rays without a return
    assert scan[hits].max() <= 12.02 / (SIZE[0] / 2)  # normalized by the map's half side (>= 5 m)
    # Walls survive the 64 x 64 raster (max pooling): every map keeps its outer walls.
    assert all(o.any(axis=1).sum() > 30 and o.any(axis=0).sum() > 30 for o in occ)
