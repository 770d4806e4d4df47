"""Replanning sessions as robots drive them (diffnav_server.engine.replanning), on the bundled models.

The bundled models (models/) are what a robot gets: these tests drive them on held-out scenes the
way a robot does (diffnav_eval.robot_loop) and check the session's promises: it reaches the goal at
any speed, never sends the robot back over what it drove, relocalizes a robot that jumped, and
says arrived only at the goal; on a real map it keeps its clear path rather than repair the
model's every replan.
"""

import numpy as np
import pytest
from diffnav_eval.robot_loop import GOAL_TOLERANCE, RobotConfig, drive
from diffnav_eval.scenes import two_rooms
from diffnav_eval.testsets import scenarios
from diffnav_server.engine import Engine, InvalidError, Odometry, Pose, Scan
from diffnav_server.engine.tracking import fits_near, motion_log_prior, odometry_motion, reweighed
from diffnav_server.engine.types import GoalTolerance

from diffnav.constants import CELL
from diffnav.diffusion.posterior import SCAN_TEMPERATURE, Modes
from diffnav.footprint import ClearanceMap
from diffnav.maps import MapFrame, OccupancyMap, load_ros_yaml
from diffnav.metrics import localization_ok
from diffnav.paths import arclength, project
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.se2 import between, compose
from diffnav.sim.lidar import raycast


@pytest.fixture(scope="module")
def scenes():
    return scenarios("circles", 4, seed=77)  # held out: not the report's seeds


@pytest.fixture
def engine(tmp_path):
    eng = Engine.from_dirs(None, tmp_path / "data")  # the bundled models
    yield eng
    eng.close()


def _post(engine, scene) -> str:
    return engine.put_map(OccupancyMap(scene.occupancy.astype(bool), CELL, -1.0, -1.0)).map_id


def _scan(scene, pose) -> Scan:
    ranges = raycast(scene.occupancy, pose)
    return Scan(np.where(np.isfinite(ranges), ranges, np.nan))


@pytest.mark.parametrize("speed", [0.25, 3.0])
def test_robots_reach_the_goal_at_any_speed(engine, scenes, speed):
    runs = [
        drive(engine, _post(engine, s), s, RobotConfig(speed=speed), seed=i) for i, s in enumerate(scenes[:2])
    ]
    for run in runs:
        assert run.success, (speed, run.goal_distance, run.replans)
        assert not run.false_arrival and run.goal_distance <= GOAL_TOLERANCE


def test_warm_starts_never_run_back_over_what_was_driven(engine, scenes):
    """Every warm start begins at the robot's predicted progress along the last path, or beyond it."""
    scene = scenes[2]
    map_id = _post(engine, scene)
    seen = []
    warm_starts = engine.replanner.warm_starts

    def spy(requests):
        seen.extend((r.previous.copy(), r.predicted.copy()) for r in requests)
        return warm_starts(requests)

    engine.replans.process = spy
    sid, opening = engine.open_session(map_id, _scan(scene, scene.start), Pose(*scene.goal), 64, 5, seed=1)
    true, path = scene.start.copy(), np.array([[p.x, p.y, p.theta] for p in opening.path])
    for step in range(12):
        motion = np.array([0.5 * CELL * (1 + step % 4), 0.0, 0.0])  # 0.5 .. 2 cells, straight on
        true = true + [motion[0] * np.cos(true[2]), motion[0] * np.sin(true[2]), 0.0]
        answer = engine.replan(sid, _scan(scene, true), Odometry(*motion))
        previous, predicted = seen[-1]
        assert project(path, previous[0]) >= project(path, predicted) - 1e-9
        assert np.all(np.diff([project(path, p) for p in previous]) >= -1e-9)  # forward along the old path
        path = np.array([[p.x, p.y, p.theta] for p in answer.path])
    assert len(seen) == 12


def test_a_robot_that_jumped_is_relocalized(engine, scenes):
    scene = scenes[0]
    map_id = _post(engine, scene)
    sid, _ = engine.open_session(map_id, _scan(scene, scene.start), Pose(*scene.goal), 64, 5, seed=2)
    elsewhere = scene.path[20].copy()  # carried two thirds of the way along the expert's path
    answer = engine.replan(sid, _scan(scene, elsewhere), Odometry(0.0, 0.0, 0.0))
    assert answer.relocalized and not answer.warm_start
    assert np.hypot(answer.start.x - elsewhere[0], answer.start.y - elsewhere[1]) < 0.08
    # Found again, the next replan tracks.
    assert not engine.replan(sid, _scan(scene, elsewhere), Odometry(0.0, 0.0, 0.0)).relocalized


def test_arrival_is_the_estimate_and_the_goal(engine, scenes):
    scene = scenes[1]
    map_id = _post(engine, scene)
    goal = scene.start + [0.01, -0.01, 0.3]  # well within 2% of the side (0.04)
    sid, opening = engine.open_session(map_id, _scan(scene, scene.start), Pose(*goal), 64, 5, seed=3)
    assert opening.arrived and len(opening.path) == 2
    assert [opening.path[-1].x, opening.path[-1].y] == pytest.approx(goal[:2])
    step = engine.replan(sid, _scan(scene, scene.start))
    assert step.arrived and len(step.path) == 2 and step.distance_to_goal < 2 * GOAL_TOLERANCE


def test_bad_steps_are_refused_and_change_nothing(engine, scenes):
    scene = scenes[0]
    map_id = _post(engine, scene)
    sid, _ = engine.open_session(map_id, _scan(scene, scene.start), Pose(*scene.goal), 16, 2, seed=4)
    scan = _scan(scene, scene.start)
    for odometry in (Odometry(float("nan"), 0, 0), Odometry(50.0, 0.0, 0.0)):
        with pytest.raises(InvalidError):
            engine.replan(sid, scan, odometry)
    with pytest.raises(InvalidError, match="rays"):
        engine.replan(sid, Scan(np.concatenate([scan.ranges, scan.ranges])))
    assert engine.replan(sid, scan).seq == 1


def test_motion_prior_pieces():
    frame = MapFrame.of(OccupancyMap(np.zeros((10, 10), bool), 0.5, 0.0, 0.0))  # 5 m: 1 normalized = 2.5 m
    np.testing.assert_allclose(odometry_motion(np.array([2.5, 0.0, 7.0]), frame), [1.0, 0.0, 7.0 - 2 * np.pi])
    with pytest.raises(InvalidError):
        odometry_motion(np.array([10.0, 0.0, 0.0]), frame)  # farther than the map's diagonal
    starts = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.0, 0.0, 1.0], [1.0, 1.0, 0.0]])
    prior = motion_log_prior(starts, np.zeros(3), driven=0.0)
    assert prior[0] == 0.0 and prior[0] > prior[1] > prior[3] and prior[0] > prior[2]
    costs, usable = np.array([30.0, 5.0, 5.0, 1.0]), np.ones(4, bool)
    assert fits_near(costs, usable, starts, np.zeros(3), 0.0, track_cost=12.0)  # sample 1: near, fits
    assert not fits_near(
        costs, usable & [True, False, True, True], starts[[0, 1, 3, 3]], np.zeros(3), 0.0, 4.0
    )


def _square_room():
    """An empty square room and two of its four poses with one scan, plus a pose the scan misses."""
    occ = np.zeros((64, 64), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    poses = np.array([[0.3, 0.3, np.pi / 4], [-0.3, 0.3, 3 * np.pi / 4], [0.0, -0.5, 0.0]])
    return occ, poses


@pytest.mark.parametrize("prior", [(0.5, 0.3, 0.2), (0.3, 0.5, 0.2)])
def test_hypotheses_are_reweighed_by_each_scan(prior):
    """A discrete Bayes filter: last weight times the scan's likelihood at each pose's peak; the
    pose the scan misses is dropped; when the alternative outweighs the tracked start it leads."""
    occ, poses = _square_room()
    model = ScanModel(occ)
    points = ScanPoints.from_scan(raycast(occ, poses[0]))
    costs = model.cost(poses, points)
    assert abs(costs[0] - costs[1]) < 0.5 and costs[2] > costs[0] + 10 * SCAN_TEMPERATURE  # alike; missed
    motion = np.array([0.02, 0.0, 0.0])
    before = compose(poses, -motion)  # (3, 3) where the hypotheses stood one replan earlier
    modes = Modes(before, np.array(prior), np.full((3, 3), 0.01), np.zeros(8, np.int64))
    after, switched = reweighed(modes, motion, poses[0], model, points)
    expected = np.array(prior[:2]) * np.exp(-(costs[:2] - costs[:2].min()) / SCAN_TEMPERATURE)
    expected = np.sort(expected / expected.sum())[::-1]
    np.testing.assert_allclose(after.weights, expected, rtol=0.05)  # refined peaks cost ~ the exact poses
    assert switched == (prior[1] > prior[0])
    lead, other = (1, 0) if switched else (0, 1)
    assert localization_ok(after.poses[0], poses[lead], 0.01)
    assert localization_ok(after.poses[1], poses[other], 0.01)
    if not switched:
        np.testing.assert_array_equal(after.poses[0], poses[0])  # the tracked start itself
    # One hypothesis left: nothing to weigh.
    alone, switched = reweighed(
        Modes(before[:1], np.ones(1), np.zeros((1, 3)), np.zeros(0)), motion, poses[0], model, points
    )
    assert not switched and alone.weights.tolist() == [1.0] and np.array_equal(alone.poses[0], poses[0])


def test_a_robot_whose_scan_fits_two_rooms_is_not_told_it_arrived(engine):
    """Two identical rooms, the goal where the robot stands: the scan fits the twin pose in the
    other room as well, so the session keeps both hypotheses and does not say arrived, opening
    or replanning; with a tolerance that takes in both rooms it does."""
    scene = two_rooms()
    map_id = _post(engine, scene)
    scan = _scan(scene, scene.pose)
    goal = Pose(*scene.pose)
    sid, opening = engine.open_session(map_id, scan, goal, 64, 5, seed=5)
    for answer in (opening, engine.replan(sid, scan, Odometry(0.0, 0.0, 0.0))):
        poses = np.array([[m.pose.x, m.pose.y, m.pose.theta] for m in answer.modes])
        weights = np.array([m.weight for m in answer.modes])
        for true in scene.modes:  # each room's pose holds a real share of the weight
            on = [localization_ok(p, true, 0.02) for p in poses]
            assert weights[on].sum() >= 0.2, (true, poses, weights)
        assert not answer.arrived
    wide = GoalTolerance(xy=100.0)
    sid, opening = engine.open_session(map_id, scan, goal, 64, 5, seed=5, goal_tolerance=wide)
    assert opening.arrived and engine.replan(sid, scan, Odometry(0.0, 0.0, 0.0)).arrived


def test_a_session_on_a_real_map_keeps_its_clear_path_instead_of_repairing_it(engine, monkeypatch):
    """tb3_sandbox at robot_radius 0.15, a robot driven 0.25 m along each answer: the model (a
    pixel of the map 0.3 m) pulls every warm start back onto the posted cells, and the session
    answers what is left of its last answer instead of repairing it (before: a repair_path call
    every replan, half of them on a blocked path). Every answer is clear by the exact check and
    starts at the tracked pose. A robot that jumped is relocalized and keeps no old path."""
    import diffnav_server.engine.answers as answers_module
    from diffnav_eval.native_maps import engine_scan, native_map, native_poses, native_scans, plan_pairs
    from diffnav_eval.raster_real_maps import known_free
    from repo_paths import NAV2_MAPS

    occ = load_ros_yaml(NAV2_MAPS / "tb3_sandbox.yaml")
    nm = native_map("tb3_sandbox", occ, known_free(NAV2_MAPS / "tb3_sandbox.yaml", occ))
    repairs, repair, answer = [], answers_module.repair_path, engine.answers.answer
    monkeypatch.setattr(answers_module, "repair_path", lambda *a: repairs.append(1) or repair(*a))
    previous = []  # the last answer each answer was given (None: none)
    monkeypatch.setattr(
        engine.answers, "answer", lambda *a, **k: previous.append(k.get("previous")) or answer(*a, **k)
    )
    rng = np.random.default_rng(1)
    true, goal = plan_pairs(nm, 1, rng)[0]
    map_id = engine.put_map(occ).map_id
    scan = engine_scan(native_scans(nm, true[None], rng)[0])
    sid, reply = engine.open_session(map_id, scan, Pose(*goal), seed=1, robot_radius=0.15)
    repairs.clear()
    for _ in range(10):
        path = np.array([[p.x, p.y, p.theta] for p in reply.path])
        s = arclength(path)
        ahead = np.array([np.interp(min(0.25, s[-1]), s, path[:, k]) for k in range(2)])
        command = between(path[0], np.array([*ahead, np.arctan2(*(ahead - path[0, :2])[::-1])]))
        true = compose(true, command)
        reply = engine.replan(sid, engine_scan(native_scans(nm, true[None], rng)[0]), Odometry(*command))
        path = np.array([[p.x, p.y, p.theta] for p in reply.path])
        assert reply.collision_free and ClearanceMap(occ).path_clear(path, 0.15)
        assert not reply.relocalized and np.hypot(*(path[0, :2] - true[:2])) < 0.05
        assert previous[-1] is not None
    assert len(repairs) <= 1
    far = native_poses(nm, 1, rng)[0]  # carried away
    jumped = engine.replan(sid, engine_scan(native_scans(nm, far[None], rng)[0]), Odometry(0.0, 0.0, 0.0))
    assert jumped.relocalized and previous[-1] is None
    assert np.hypot(jumped.start.x - far[0], jumped.start.y - far[1]) < 0.05
