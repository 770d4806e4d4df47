"""Answers on real maps: the posted map's own measurement model (diffnav_server.engine.answers.NativeScan),
and a tracked session's last answer kept while it is clear."""

import numpy as np
import pytest
from diffnav_server.engine import Scan
from diffnav_server.engine.answers import NATIVE_REFINE, Answers
from diffnav_server.engine.engine import EngineLimits
from diffnav_server.engine.types import GoalTolerance
from repo_paths import NAV2_MAPS
from scipy import ndimage

from diffnav.constants import CELL
from diffnav.diffusion.posterior import Modes
from diffnav.footprint import ClearanceMap
from diffnav.maps import MapFrame, OccupancyMap, load_ros_yaml
from diffnav.path_repair import repair_path
from diffnav.paths import arclength, straight
from diffnav.sim.lidar import raycast_metric


class Encoded:  # what Answers.native reads of an encoded map
    def __init__(self, occ):
        self.frame = MapFrame.of(occ)


def test_only_maps_finer_than_the_raster_get_their_own_model():
    answers = Answers(EngineLimits())
    coarse = OccupancyMap(np.zeros((64, 64), bool), CELL, -1.0, -1.0)  # one cell = one model pixel
    scan = Scan(np.full(64, 0.5))
    assert answers.native("coarse", coarse, Encoded(coarse), scan) is None
    ros = load_ros_yaml(NAV2_MAPS / "tb3_sandbox.yaml")  # 384 cells at 0.05 m: 6 cells a model pixel
    native = answers.native("ros", ros, Encoded(ros), scan)
    assert native is not None and len(native.points.hit_angle) == 64


def test_prefine_refines_the_best_samples_on_the_posted_cells():
    """The NATIVE_REFINE usable samples of lowest native cost move to lower cost; the others stay."""
    ros = load_ros_yaml(NAV2_MAPS / "tb3_sandbox.yaml")
    rng = np.random.default_rng(3)
    free = np.argwhere(~ros.grid)
    r, c = free[rng.integers(len(free))]
    true = np.array([ros.origin_x + (c + 0.5) * 0.05, ros.origin_y + (r + 0.5) * 0.05, 0.7])
    ranges = raycast_metric(ros, true[None])[0]  # (64,) inf = no hit
    scan = Scan(np.where(np.isfinite(ranges), ranges, np.nan))
    enc = Encoded(ros)
    native = Answers(EngineLimits()).native("ros", ros, enc, scan)
    metric = true + np.column_stack(
        [rng.normal(0, 0.15, 80), rng.normal(0, 0.15, 80), rng.normal(0, 0.05, 80)]
    )
    starts = enc.frame.to_norm(metric)  # (80, 3) samples around the truth, a model pixel or so off
    usable = np.ones(80, bool)
    out = native.prefine(starts, usable, NATIVE_REFINE)
    before, after = native.cost(starts), native.cost(out)
    moved = np.any(out != starts, axis=1)
    assert moved.sum() <= NATIVE_REFINE and np.all(after[moved] < before[moved])
    assert np.all(after[~moved] == before[~moved])
    best = enc.frame.to_metric(out[np.argmin(after)])
    assert np.hypot(*(best[:2] - true[:2])) < 0.05  # sub-cell on a 0.05 m map from 0.15 m off


def _sandbox_scene(seed: int, returns: int = 40):
    """A pose 0.3 m clear of the sandbox's walls whose scan has at least `returns` of 64 (its open
    sides leave some scans a handful)."""
    ros = load_ros_yaml(NAV2_MAPS / "tb3_sandbox.yaml")
    rng = np.random.default_rng(seed)
    free = np.argwhere(~ros.grid & (ndimage.distance_transform_edt(~ros.grid) > 6))
    while True:
        r, c = free[rng.integers(len(free))]
        true = np.array(
            [ros.origin_x + (c + 0.5) * 0.05, ros.origin_y + (r + 0.5) * 0.05, rng.uniform(-3, 3)]
        )
        ranges = raycast_metric(ros, true[None])[0]  # (64,) inf = no hit
        if np.isfinite(ranges).sum() >= returns:
            return ros, true, Scan(np.where(np.isfinite(ranges), ranges, np.nan)), rng


@pytest.mark.parametrize("seed", range(3))
def test_native_choice_finds_the_pose_no_sample_is_near_and_it_lies_in_modes_0(seed):
    """Samples all metres off (a model that never saw the map): the bounded search of the posted
    map still finds the truth, as the answer or, on this point-symmetric map, as a mode beside its
    twin; the answer fits as well, is a sample slot of modes[0], and the weights a distribution."""
    ros, true, scan, rng = _sandbox_scene(seed)
    enc = Encoded(ros)
    native = Answers(EngineLimits()).native("ros", ros, enc, scan)
    far = true + np.column_stack(
        [rng.choice([-1, 1], (64, 2)) * rng.uniform(2.0, 4.0, (64, 2)), rng.normal(0, 2, 64)]
    )
    starts = enc.frame.to_norm(far)  # (64, 3)
    choice = native.choose(starts, np.ones(64, bool))
    modes = enc.frame.to_metric(choice.modes.poses)  # (K, 3)
    near = (np.hypot(*(modes[:, :2] - true[:2]).T) < 0.25) & (
        np.abs(np.angle(np.exp(1j * (modes[:, 2] - true[2])))) < 0.1
    )
    assert near.any()
    # as good a fit as the truth (the sandbox's open sides leave some scans 19 returns of 64)
    assert native.cost(choice.start[None])[0] <= native.cost(enc.frame.to_norm(true)[None])[0] + 0.3
    assert choice.modes.members[choice.index] == 0 and np.allclose(
        choice.start, choice.modes.poses[0], atol=0.05
    )
    assert choice.modes.weights.sum() == pytest.approx(1.0) and np.all(np.diff(choice.modes.weights) <= 1e-12)
    assert len(choice.density) == 64


def test_native_choice_with_too_few_returns_is_the_samples_own():
    ros, true, _, rng = _sandbox_scene(0)
    scan = Scan(np.array([1.0, 1.5] + [np.nan] * 62))  # two returns: nothing to search with
    enc = Encoded(ros)
    native = Answers(EngineLimits()).native("ros", ros, enc, scan)
    starts = enc.frame.to_norm(true + rng.normal(0, 0.2, (32, 3)))
    choice = native.choose(starts, np.ones(32, bool))
    assert choice.modes.members[choice.index] == 0 and np.isfinite(choice.start).all()


def test_a_many_ray_scan_ranks_the_samples_on_a_thinned_copy_and_answers_on_all_rays():
    ros, true, _, rng = _sandbox_scene(4)
    angles = np.arange(720) * 2 * np.pi / 720
    ranges = raycast_metric(ros, true[None], angles)[0]
    scan = Scan(np.where(np.isfinite(ranges), ranges, np.nan), 0.0, 2 * np.pi / 720)
    enc = Encoded(ros)
    native = Answers(EngineLimits()).native("ros", ros, enc, scan)
    assert len(native.points.hit_range) > 64 >= len(native.few.hit_range) > 0
    starts = enc.frame.to_norm(true + np.column_stack([rng.uniform(-3, 3, (48, 2)), rng.uniform(-3, 3, 48)]))
    choice = native.choose(starts, np.ones(48, bool))
    assert (
        native.cost(choice.start[None])[0] <= native.cost(enc.frame.to_norm(true)[None])[0] + 0.3 * 720 / 64
    )
    assert choice.modes.members[choice.index] == 0


class Loaded:  # what Answers.answer reads of a loaded model
    ref = "joint@test"


def _posted_distance(occ: OccupancyMap, path: np.ndarray) -> float:
    """Least distance from points every 2 mm along the path to the obstacle squares, by brute
    force (independent of diffnav.footprint; within 1 mm of the exact distance)."""
    pieces = []
    for a, b in zip(path[:-1, :2], path[1:, :2], strict=True):
        u = np.linspace(0.0, 1.0, int(np.hypot(*(b - a)) / 0.002) + 2)
        pieces.append(a + u[:, None] * (b - a))
    rows, cols = np.nonzero(occ.grid)
    centers = np.array([occ.origin_x, occ.origin_y]) + (np.stack([cols, rows], 1) + 0.5) * occ.resolution
    least = np.inf
    for dense in np.array_split(np.concatenate(pieces), 64):  # (P, 2) a chunk at a time
        gaps = np.maximum(np.abs(dense[:, None] - centers[None]) - occ.resolution / 2, 0.0)  # (P, K, 2)
        least = min(least, float(np.hypot(gaps[..., 0], gaps[..., 1]).min()))
    return least


def _sandbox_detour():
    """tb3_sandbox: a start and a goal in its known free space whose straight line runs through an
    obstacle at 0.15 m, and the line repaired (a clear path between them)."""
    from diffnav_eval.native_maps import native_map, plan_pairs
    from diffnav_eval.raster_real_maps import known_free

    occ = load_ros_yaml(NAV2_MAPS / "tb3_sandbox.yaml")
    nm = native_map("tb3_sandbox", occ, known_free(NAV2_MAPS / "tb3_sandbox.yaml", occ))
    for start, goal in plan_pairs(nm, 8, np.random.default_rng(2)):
        line = straight(start, goal, 32)  # (32, 3)
        detour, ok = repair_path(nm.clearance, line, 0.15)
        if ok and detour is not line:
            return occ, line, detour
    raise AssertionError("no blocked pair")


def test_a_blocked_path_keeps_the_rest_of_the_last_answer_while_that_is_clear(monkeypatch):
    """A tracked session's model path runs through a wall again: what is left of its last answer
    (the detour) from the robot is the answer, with no repair, clear by brute force, from the
    robot to the model path's end. A last answer that is blocked too, none (a plan, a relocalized
    session) or the arrival path are repaired as before."""
    import diffnav_server.engine.answers as answers_module

    occ, line, detour = _sandbox_detour()
    enc, radius = Encoded(occ), 0.15
    repairs = []
    monkeypatch.setattr(answers_module, "repair_path", lambda *a: repairs.append(1) or repair_path(*a))
    answers = Answers(EngineLimits(direct_reach=0.0))  # no straight segment near the goal here
    s = arclength(detour)
    robot = np.array(
        [np.interp(0.15 * s[-1], s, detour[:, 0]), np.interp(0.15 * s[-1], s, detour[:, 1]), 0.3]
    )
    fresh = enc.frame.to_norm(straight(robot, line[-1], 32))  # the model's path: through the wall
    modes = Modes(fresh[:1], np.ones(1), np.zeros((1, 3)), np.zeros(1, np.int64))

    def answer(previous, tolerance=None):
        out = answers.answer(
            Loaded, "ros", occ, enc, fresh, fresh[-1], modes, tolerance, line[-1], radius, previous
        )
        return out, np.array([[p.x, p.y, p.theta] for p in out.plan.path])

    last = enc.frame.to_norm(detour).astype(np.float32)  # as a session stores it
    kept, path = answer(last)
    assert not repairs and kept.plan.collision_free
    np.testing.assert_allclose(path[[0, -1]], enc.frame.to_metric(fresh[[0, -1]]), rtol=0, atol=1e-9)
    assert _posted_distance(occ, path) >= radius - 1e-3 and ClearanceMap(occ).path_clear(path, radius)
    np.testing.assert_allclose(kept.path_n, enc.frame.to_norm(path), rtol=0, atol=1e-12)
    for previous in (fresh, None):  # blocked itself, or none: the fresh path is repaired
        repaired, path = answer(previous)
        assert len(repairs) == 1 and repaired.plan.collision_free
        assert _posted_distance(occ, path) >= radius - 1e-3
        repairs.clear()
    arrival, path = answer(last, GoalTolerance(xy=100.0))  # the estimate and the goal, not the detour
    assert len(repairs) == 1 and len(path) == 2
