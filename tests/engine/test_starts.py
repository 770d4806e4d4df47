"""The localizer stage of plans (diffnav_server.engine.starts), on tiny exported models."""

import numpy as np
import pytest
from diffnav_server.engine import Engine, Scan

from diffnav.constants import CELL
from diffnav.diffusion.posterior import Choice, find_modes
from diffnav.maps import OccupancyMap
from diffnav.scan_model import ScanModel
from diffnav.sim.lidar import raycast


@pytest.fixture
def room(tiny_models_dir, tmp_path):
    """An engine, a walled 64 x 64 room with a block, posted at one cell per model pixel (metric =
    normalized frame), a true pose and its scan."""
    occ = np.zeros((64, 64), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[20:30, 36:50] = True
    engine = Engine.from_dirs(tiny_models_dir, tmp_path / "data")
    map_id = engine.put_map(OccupancyMap(occ, CELL, -1.0, -1.0)).map_id
    pose = np.array([-0.4, 0.3, 0.7])
    ranges = raycast(occ, pose)
    yield engine, map_id, occ, pose, Scan(np.where(np.isfinite(ranges), ranges, np.nan))
    engine.close()


def _inputs(engine, map_id, scan):
    m = engine.registry.get(None, kind="joint")
    _, _, enc, scan_n = engine._prepare(m, map_id, scan)
    return m, enc, scan_n


def _choice_at(start: np.ndarray) -> Choice:
    starts = start[None]
    return Choice(0, start, np.ones(1), np.zeros(1), find_modes(starts, np.zeros(1)))


def test_the_stage_runs_only_when_the_scan_does_not_fit_the_start(room):
    engine, map_id, occ, pose, scan = room
    m, enc, scan_n = _inputs(engine, map_id, scan)
    stage = engine.starts
    rng = np.random.default_rng(0)
    args = (m, map_id, scan, enc, scan_n)
    truth = ScanModel(occ)  # the cost computed here, independently of the engine's caches
    points = engine.answers.scan_points(scan_n)
    assert truth.cost(pose[None], points)[0] <= engine.limits.track_cost
    assert stage.localized(*args, _choice_at(pose), "posterior", None, None, rng) is None
    far = pose + [0.9, -0.8, 2.0]
    assert stage.localized(*args, _choice_at(far), "kde", None, None, rng) is None  # the paper's rule
    located = stage.localized(*args, _choice_at(far), "posterior", None, None, rng)
    assert located is not None  # a pose that far off fits worse than the localizer's answer
    assert truth.cost(located.start[None], points)[0] < truth.cost(far[None], points)[0]
    assert np.isclose(located.modes.weights.sum(), 1.0)


def test_paths_drawn_from_a_known_start_start_there(room):
    engine, map_id, occ, pose, scan = room
    m, enc, scan_n = _inputs(engine, map_id, scan)
    goal = np.array([0.5, -0.5, 0.0])
    rng = np.random.default_rng(1)
    drawn = engine.starts.drawn_from(m, enc, scan_n, goal, _choice_at(pose), 8, 3, rng)
    assert drawn.from_start and drawn.paths.shape == (8, m.manifest.horizon, 3)
    assert np.abs(drawn.paths[:, 0] - pose).max() < 1e-5  # every path leaves from the known start
    assert not drawn.usable.any() or drawn.usable[drawn.choice.index]
    assert (drawn.choice.modes.members == 0).all() and np.array_equal(drawn.choice.start, pose)


def test_a_start_off_its_samples_path_gets_paths_of_its_own(room):
    engine, map_id, occ, pose, scan = room
    paths = np.zeros((2, 4, 3))
    paths[:, :, 0] = np.linspace(-0.5, 0.5, 4)  # both paths leave from (-0.5, 0)
    near = Choice(1, np.array([-0.5 + 1.5 * CELL, 0.0, 0.0]), np.ones(2), np.zeros(2), None)
    far = Choice(1, np.array([-0.5, 3 * CELL, 0.0]), np.ones(2), np.zeros(2), None)
    assert not engine.starts.off_its_path(paths, near)  # a refinement's reach: re-anchored
    assert engine.starts.off_its_path(paths, far)
