"""Both selection rules on hand-built sample sets with known answers: a dense cluster off the truth
and one sample at it. KDE takes the cluster, the scan rule the true sample; Table I and the
localization curves judge both picks of the very same samples."""

import numpy as np
from diffnav_eval.ambiguity import pick_mode
from diffnav_eval.localization_curves import run_localization_curves
from diffnav_eval.navigator import Navigator, select_samples
from diffnav_eval.scenes import asymmetric_room, square_room
from diffnav_eval.table1 import run_table1
from diffnav_eval.testsets import LocalizationScenes, scenarios

from diffnav.diffusion.posterior import RULES
from diffnav.se2 import wrap_angle
from diffnav.sim.lidar import add_range_noise, raycast

CLUSTER = 12  # wrong samples per scene: the KDE's densest point


def with_wrong_cluster(truth: np.ndarray, offset) -> np.ndarray:
    """CLUSTER copies of `truth` with the start pose moved by offset, then truth itself (last).

    # (N, 3), (3,) -> (CLUSTER + 1, N, 3)
    """
    samples = np.repeat(truth[None], CLUSTER + 1, axis=0)
    samples[:CLUSTER, 0] += offset
    samples[:, 0, 2] = wrap_angle(samples[:, 0, 2])
    return samples


class FixedNavigator:
    """A bundle's stand-in whose samples for each scene are given, so the rules choose from known sets."""

    def __init__(self, kind: str, scans: np.ndarray, poses: np.ndarray):
        self.kind, self.scans, self.poses = kind, scans, poses  # (M, R), (M, S, N, 3)

    def sample(self, occupancy, scans, num_samples, steps, rng, goals=None):
        rows = [int(np.flatnonzero((self.scans == s).all(axis=1))[0]) for s in scans]  # scenes asked for
        poses = self.poses[rows]
        return select_samples(poses, Navigator._valid(self, occupancy, poses), occupancy, scans)


def room_scenes() -> LocalizationScenes:
    """The asymmetric room seen from two poses (one raster each), with noisy scans."""
    scene = asymmetric_room()
    poses = np.stack([scene.pose, [0.45, -0.05, 2.3]])  # (2, 3)
    occupancy = np.stack([scene.occupancy] * 2)  # (2, 64, 64)
    scans = add_range_noise(raycast(scene.occupancy, poses), np.random.default_rng(0))  # (2, 64)
    return LocalizationScenes(occupancy, poses, scans)


def test_scan_rule_takes_the_true_sample_where_kde_takes_the_dense_wrong_cluster():
    sc = room_scenes()
    # Scene 0: the truth is the last sample; scene 1: the first (each scene is scored on its own scan).
    poses = np.stack([with_wrong_cluster(p[None], [0.1, 0.0, 0.0]) for p in sc.poses])  # (2, S, 1, 3)
    poses[1] = poses[1, ::-1]
    samples = select_samples(poses, np.ones(poses.shape[:2], bool), sc.occupancy, sc.scans)
    assert set(samples.chosen) == set(RULES) == set(samples.seconds)
    np.testing.assert_array_equal(samples.chosen["scan"], [CLUSTER, 0])
    assert samples.chosen["kde"][0] < CLUSTER and samples.chosen["kde"][1] > 0
    np.testing.assert_allclose(samples.best("scan")[:, 0], sc.poses)
    assert samples.best("kde").shape == (2, 1, 3)
    assert samples.scan_cost.shape == (2, CLUSTER + 1)


def test_scan_rule_never_takes_a_rejected_sample():
    sc = room_scenes()
    poses = with_wrong_cluster(sc.poses[0][None], [0.1, 0.0, 0.0])[None]  # (1, S, 1, 3)
    valid = np.ones(poses.shape[:2], bool)
    valid[0, -1] = False  # the true sample's path collided: it is out however well the scan fits it
    samples = select_samples(poses, valid, sc.occupancy[:1], sc.scans[:1])
    assert samples.chosen["scan"][0] < CLUSTER


def test_table1_judges_both_rules_on_the_same_samples():
    scenes = scenarios("circles", 2, seed=5)
    scans = np.stack([s.scan_noisy for s in scenes])
    # Every scene: the expert path, and a cluster of copies whose start heading is turned around.
    poses = np.stack([with_wrong_cluster(s.path, [0.0, 0.0, np.pi]) for s in scenes])  # (2, S, N, 3)
    results, panels = run_table1(
        FixedNavigator("joint", scans, poses), {"circles": scenes}, None, steps=(1,), panels_per_family=1
    )
    kde, scan = (results["circles"]["diffusion"][rule][0] for rule in ("kde", "scan"))
    assert kde["success_0.02"] == 0.0 and kde["failures"]["not_localized"] == 2
    assert scan["success_0.02"] == 1.0 and scan["success_0.05"] == 1.0
    assert abs(scan["length_increase"]) < 1e-9
    np.testing.assert_allclose(panels[0]["path_scan"], scenes[0].path)


def test_localization_curves_measure_raw_samples_and_both_picks():
    sc = room_scenes()
    shift = 0.15  # the cluster's position error: beyond 5% (0.1)
    poses = np.stack([with_wrong_cluster(p[None], [shift, 0.0, 0.0]) for p in sc.poses])  # (2, S, 1, 3)
    curves = run_localization_curves(FixedNavigator("localizer", sc.scans, poses), {"room": sc}, None, (1,))
    c = curves["room"]
    assert c["within_2pct_kde"] == [0.0] and c["within_5pct_kde"] == [0.0]
    assert c["within_2pct_scan"] == [1.0] and c["mse_scan"] == [0.0] and c["mae_scan"] == [0.0]
    np.testing.assert_allclose(c["mse_kde"], [shift**2])
    np.testing.assert_allclose(c["mae_kde"], [shift])
    np.testing.assert_allclose(c["within_2pct_raw"], [1 / (CLUSTER + 1)])
    np.testing.assert_allclose(c["mae_raw"], [shift * CLUSTER / (CLUSTER + 1)])
    assert c["classical"]["within_2pct"] == 1.0


def test_pick_mode_names_the_mode_a_pick_lies_on():
    modes = square_room().modes  # (4, 3)
    assert pick_mode(modes[2] + [0.05, -0.05, 0.2], modes) == 2
    assert pick_mode(modes[3] + [0.0, 0.0, 0.3], modes) == 3  # heading pi + 0.3 wraps around
    assert pick_mode(modes[1] + [0.15, 0.0, 0.0], modes) is None
