"""The engine on real maps (finer than half a model pixel): the posted-map stage answers from the
map's own cells whatever the model proposes (the tiny test models propose nonsense), on
non-square maps with unknown borders and on large 0.02 m maps."""

import time

import numpy as np
import pytest
from diffnav_server.engine import Engine, Pose, Scan

from diffnav.footprint import ClearanceMap
from diffnav.maps import from_occupancy_grid
from diffnav.sim.indoor import free_poses, sample_indoor
from diffnav.sim.lidar import lidar_returns, raycast_metric

ANGLES = np.arange(64) * 2 * np.pi / 64


@pytest.fixture
def engine(tiny_models_dir, tmp_path):
    e = Engine.from_dirs(tiny_models_dir, tmp_path / "data")
    yield e
    e.close()


def _posted(indoor):
    """The world as a robot posts it: OccupancyGrid values, unknown (-1) outside the walls."""
    occ = indoor.occ_map
    return from_occupancy_grid(
        occ.width,
        occ.height,
        occ.resolution,
        occ.origin_x,
        occ.origin_y,
        indoor.occupancy_data().ravel().tolist(),
    )


def _scan(occ, pose, rng) -> Scan:
    ranges = lidar_returns(raycast_metric(occ, pose[None], ANGLES), rng, 12.0, 0.02)[0]
    return Scan(np.where(np.isfinite(ranges), ranges, np.nan), 0.0, 2 * np.pi / 64, 12.0)


def _within(pose: Pose, true, xy=0.5, turn=0.1745) -> bool:  # 0.5 m, 10 degrees
    est = pose.to_array()
    return np.hypot(*(est[:2] - true[:2])) <= xy and abs(np.angle(np.exp(1j * (est[2] - true[2])))) <= turn


def test_localize_and_plan_on_a_non_square_map_with_an_unknown_border(engine):
    rng = np.random.default_rng(11)
    indoor = sample_indoor(rng, resolution=0.05, size=(16.0, 9.0))
    occ = _posted(indoor)
    assert occ.width != occ.height and (indoor.occupancy_data() == -1).mean() > 0.05
    map_id = engine.put_map(occ).map_id
    poses = free_poses(indoor, 4, rng, clearance=0.3)
    right = 0
    for k, pose in enumerate(poses):
        answer = engine.localize(map_id, _scan(occ, pose, rng), 64, 4, seed=k)
        right += _within(answer.pose, pose)
        first = answer.modes[0]
        assert answer.confidence == pytest.approx(first.weight)
        assert sum(m.weight for m in answer.modes) == pytest.approx(1.0)
        assert np.hypot(answer.pose.x - first.pose.x, answer.pose.y - first.pose.y) < 1.5  # in modes[0]
    assert right >= 3  # a symmetric world may hold a twin of one scan
    start, goal = poses[0], poses[1]
    plan = engine.plan(map_id, _scan(occ, start, rng), Pose(*goal), 16, 3, 0, robot_radius=0.15)
    path = np.array([p.to_array() for p in plan.path])
    assert plan.collision_free == ClearanceMap(occ).path_clear(path, 0.15)
    if _within(plan.start, start):
        assert np.hypot(*(path[0, :2] - start[:2])) <= 0.5


def test_a_large_fine_map_localizes_in_bounded_time(engine):
    """82 m x 20 m at 0.02 m (4096 x 1024 cells): the first call builds the per-map structures,
    later calls only search."""
    rng = np.random.default_rng(5)
    indoor = sample_indoor(rng, resolution=0.02, size=(80.0, 19.0))
    occ = _posted(indoor)
    assert max(occ.width, occ.height) <= 4096
    map_id = engine.put_map(occ).map_id
    pose = free_poses(indoor, 1, rng, clearance=0.3)[0]
    scan = _scan(occ, pose, rng)
    engine.localize(map_id, scan, 32, 2, seed=0)  # builds and caches
    t = time.perf_counter()
    answer = engine.localize(map_id, scan, 32, 2, seed=1)
    assert time.perf_counter() - t < 5.0  # ~0.2 s on the 2-core machine; generous for its load
    assert np.isfinite(answer.pose.to_array()).all() and answer.modes


def test_a_session_on_a_real_map_tracks_on_its_own_cells(engine):
    """A robot driving a session on a 0.05 m map: each replan's start is the odometry prediction
    refined on the posted cells (a model pixel here is ~0.25 m), never a relocalization."""
    from diffnav_server.engine import Odometry

    from diffnav.se2 import between, compose

    rng = np.random.default_rng(3)
    indoor = sample_indoor(rng, resolution=0.05, size=(14.0, 12.0))
    occ = _posted(indoor)
    map_id = engine.put_map(occ).map_id
    start, goal = free_poses(indoor, 2, rng, clearance=0.4)
    sid, opened = engine.open_session(map_id, _scan(occ, start, rng), Pose(*goal), 16, 3, seed=0)
    assert _within(opened.start, start, xy=0.05)  # the posted-map search, whatever the tiny models say
    true, estimate = start.copy(), opened.start.to_array()
    for _ in range(6):
        step = between(estimate, compose(estimate, np.array([0.2, 0.0, 0.1])))  # 0.2 m ahead, turning
        true = compose(true, step + rng.normal(0.0, [0.01, 0.01, 0.005]))  # wheels slip
        answer = engine.replan(sid, _scan(occ, true, rng), Odometry(*step.tolist()))
        estimate = answer.start.to_array()
        assert not answer.relocalized and np.hypot(*(estimate[:2] - true[:2])) < 0.05
