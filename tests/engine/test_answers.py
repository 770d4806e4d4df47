"""Answers on real maps: the posted map's own measurement model (diffnav_server.engine.answers.NativeScan)."""

import numpy as np
from diffnav_server.engine import Scan
from diffnav_server.engine.answers import NATIVE_REFINE, Answers
from diffnav_server.engine.engine import EngineLimits
from repo_paths import NAV2_MAPS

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
