"""Answers on real maps: the posted map's own measurement model (diffnav_server.engine.answers.NativeScan)."""

import numpy as np
import pytest
from diffnav_server.engine import Scan
from diffnav_server.engine.answers import NATIVE_REFINE, Answers
from diffnav_server.engine.engine import EngineLimits
from repo_paths import NAV2_MAPS
from scipy import ndimage

from diffnav.constants import CELL
from diffnav.maps import MapFrame, OccupancyMap, load_ros_yaml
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
