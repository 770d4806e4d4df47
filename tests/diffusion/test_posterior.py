"""The posterior rule and pose modes (diffnav.diffusion.posterior) against independent computations."""

import numpy as np
import pytest

from diffnav.constants import CELL
from diffnav.diffusion.posterior import (
    FREE_CHECKS,
    MAX_MODES,
    SCAN_TEMPERATURE,
    SHARE_POWER,
    Modes,
    choose,
    find_modes,
    log_weights,
    nearest_member,
)
from diffnav.diffusion.selection import KDE_BANDWIDTH_HEADING, KDE_BANDWIDTH_XY
from diffnav.metrics import localization_ok
from diffnav.scan_model import ScanModel, ScanPoints
from diffnav.se2 import wrap_angle
from diffnav.sim.lidar import raycast


def test_log_weights_normalize_over_the_usable_samples():
    costs = np.array([1.0, 3.0, np.inf, 2.0])
    logw = log_weights(costs, np.array([True, True, True, False]), temperature=2.0)
    assert np.isneginf(logw[[2, 3]]).all()  # no finite cost / not usable
    w = np.exp(logw[:2])
    np.testing.assert_allclose(w, np.exp([-0.5, -1.5]) / np.exp([-0.5, -1.5]).sum(), rtol=1e-12)
    # none usable: every finite sample counts
    assert np.isfinite(log_weights(costs, np.zeros(4, bool))).sum() == 3


def test_two_clusters_give_two_modes_with_their_mass_and_spread():
    rng = np.random.default_rng(0)
    a = np.column_stack([rng.normal(-0.5, 0.01, 30), rng.normal(0.2, 0.01, 30), rng.normal(0.3, 0.02, 30)])
    b = np.column_stack([rng.normal(0.6, 0.01, 10), rng.normal(-0.4, 0.01, 10), rng.normal(3.1, 0.02, 10)])
    poses = np.concatenate([a, b])  # (40, 3); b straddles the heading wrap at pi
    poses[:, 2] = wrap_angle(poses[:, 2])
    logw = np.log(np.concatenate([np.full(30, 1.0), np.full(10, 4.0)]))  # b's samples weigh 4x
    modes = find_modes(poses, logw)
    assert len(modes.weights) == 2
    np.testing.assert_allclose(modes.weights, [40 / 70, 30 / 70], rtol=1e-12)  # 10 x 4 vs 30 x 1
    assert modes.confidence == modes.weights[0]
    np.testing.assert_array_equal(modes.members, np.r_[np.ones(30, int), np.zeros(10, int)])
    np.testing.assert_allclose(modes.poses[0, :2], b[:, :2].mean(axis=0), atol=1e-12)
    assert abs(wrap_angle(modes.poses[0, 2] - 3.1)) < 0.02  # the circular mean, not the mean of +-pi
    np.testing.assert_allclose(modes.spreads[1, :2], a[:, :2].std(axis=0), rtol=1e-9)
    assert modes.spreads[0, 2] < 0.05  # wrapped offsets, not 2 pi apart


def test_at_most_max_modes_and_the_rest_in_none():
    poses = np.column_stack([np.linspace(-0.9, 0.9, 12), np.zeros(12), np.zeros(12)])  # 12 far-apart poses
    modes = find_modes(poses, np.zeros(12))
    assert len(modes.weights) == MAX_MODES and (modes.members == -1).sum() == 12 - MAX_MODES
    assert modes.weights.sum() == pytest.approx(1.0)


def test_each_modes_leader_is_its_best_sample_lowest_index_on_ties():
    """Modes.leaders (one sort for all modes) against a loop over the modes' own samples: ties,
    NaN and -inf scores, samples in no mode."""
    rng = np.random.default_rng(3)
    for _ in range(200):
        count = int(rng.integers(1, 6))
        members = rng.integers(-1, count, 40)
        members[:count] = np.arange(count)  # every mode has a sample
        score = rng.choice([0.0, 1.0, 2.0, -np.inf, np.nan], 40)  # many ties
        score[members == 0] = rng.choice([-np.inf, np.nan], (members == 0).sum())  # mode 0: no score
        modes = Modes(np.zeros((count, 3)), np.full(count, 1.0 / count), np.zeros((count, 3)), members)
        expected = []
        for k in range(count):
            mine = np.flatnonzero(members == k)
            ranked = np.where(np.isnan(score[mine]), -np.inf, score[mine])
            finite = np.isfinite(ranked)
            expected.append(mine[np.argmax(ranked)] if finite.any() else mine[0])
        np.testing.assert_array_equal(modes.leaders(score), expected)
        assert [modes.best(score, k) for k in range(count)] == expected


def test_the_posterior_picks_the_pose_the_scan_fits_and_refines_it():
    """A room with a box: samples around the truth (spread) and a denser decoy cluster elsewhere.
    KDE takes the decoy; the posterior takes the truth and refines it below a pixel."""
    occ = np.zeros((64, 64), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    occ[40:48, 10:20] = True
    truth = np.array([0.1, -0.2, 0.7])
    points = ScanPoints.from_scan(raycast(occ, truth))
    rng = np.random.default_rng(1)
    near = truth + rng.normal(0.0, 1.0, (12, 3)) * [CELL, CELL, 0.02]
    decoy = np.array([-0.4, 0.5, -2.0]) + rng.normal(0.0, 0.2 * CELL, (30, 3))
    starts = np.concatenate([near, decoy])
    usable = np.ones(len(starts), bool)
    model = ScanModel(occ)
    kde = choose("kde", starts, usable, model, points)
    post = choose("posterior", starts, usable, model, points)
    assert not localization_ok(kde.start, truth, 0.02)
    assert localization_ok(post.start, truth, 0.02) and post.modes.members[post.index] == 0
    best_sample = np.min(np.hypot(*(near[:, :2] - truth[:2]).T))
    assert np.hypot(*(post.start[:2] - truth[:2])) < min(best_sample, 0.5 * CELL)
    assert post.modes.confidence > 0.9  # the decoy does not fit the scan
    # Its sample (whose path a plan re-anchors) is the mode's nearest to the refined start.
    mine = np.flatnonzero(post.modes.members == 0)
    h = np.array([KDE_BANDWIDTH_XY] * 2 + [KDE_BANDWIDTH_HEADING] * 2)

    def scaled(p):
        return np.column_stack([p[:, 0], p[:, 1], np.cos(p[:, 2]), np.sin(p[:, 2])]) / h

    assert post.index == mine[np.argmin(((scaled(starts[mine]) - scaled(post.start[None])) ** 2).sum(axis=1))]


def test_nearest_member_is_the_modes_sample_nearest_its_pose_in_bandwidths():
    """Against a loop over every sample; headings across the wrap are near (cos, sin)."""
    rng = np.random.default_rng(7)
    starts = np.column_stack([rng.uniform(-0.2, 0.2, (60, 2)), rng.uniform(-np.pi, np.pi, 60)])
    members = rng.integers(-1, 3, 60)
    poses = np.array([[0.05, -0.05, np.pi - 0.01], [-0.1, 0.1, 0.0], [0.0, 0.0, 1.0]])
    modes = Modes(poses, np.full(3, 1 / 3), np.zeros((3, 3)), members)
    h = np.array([KDE_BANDWIDTH_XY, KDE_BANDWIDTH_XY, KDE_BANDWIDTH_HEADING])
    for k in range(3):
        best, gap = None, np.inf
        for i in np.flatnonzero(members == k):
            d = (starts[i, :2] - poses[k, :2]) / h[:2]
            chord = np.array(
                [np.cos(starts[i, 2]) - np.cos(poses[k, 2]), np.sin(starts[i, 2]) - np.sin(poses[k, 2])]
            )
            g = d @ d + (chord / h[2]) @ (chord / h[2])
            if g < gap:
                best, gap = i, g
        assert nearest_member(modes, starts, k) == best


def _square_room_copies():
    """An empty square room and the four poses (90 degrees apart about its centre) with one scan.

    # -> (64, 64) bool, (4, 3)"""
    occ = np.zeros((64, 64), bool)
    occ[[0, -1], :] = occ[:, [0, -1]] = True
    corners = [(1, 1), (-1, 1), (-1, -1), (1, -1)]
    poses = np.array([[c * 0.3, s * 0.3, np.pi / 4 + k * np.pi / 2] for k, (c, s) in enumerate(corners)])
    return occ, poses


def test_equal_poses_get_equal_weights_however_near_their_samples_fell():
    """A square room has four poses with one scan. Equal numbers of samples on each, those of one
    pose all 1.5 pixels off it: the importance sum starves that pose, the peak weights do not."""
    occ, poses = _square_room_copies()
    truth = poses[0]
    points = ScanPoints.from_scan(raycast(occ, truth))
    model = ScanModel(occ)
    assert np.ptp(model.cost(poses, points)) < 0.5  # the same scan fits each copy
    rng = np.random.default_rng(2)
    offsets = rng.normal(0.0, 0.3, (4, 16, 3)) * [CELL, CELL, 0.01]
    offsets[3, :, 0] += 1.5 * CELL  # the fourth copy's samples all sit off it
    starts = (poses[:, None] + offsets).reshape(-1, 3)
    starts[:, 2] = wrap_angle(starts[:, 2])
    choice = choose("posterior", starts, np.ones(len(starts), bool), model, points)
    assert len(choice.modes.weights) == 4
    on = np.array([[localization_ok(m, p, 0.02) for p in poses] for m in choice.modes.poses])  # (4, 4)
    assert on.sum(axis=0).tolist() == [1, 1, 1, 1]  # one mode on each copy, at its peak
    assert choice.modes.weights.min() > 0.2 and np.array_equal(choice.start, choice.modes.poses[0])
    # The importance sum (find_modes' own weights) on the same clusters: the fourth copy starved.
    costs = model.cost(starts, points)
    plain = find_modes(starts, log_weights(costs, np.ones(len(starts), bool)))
    fourth = [k for k, m in enumerate(plain.poses) if localization_ok(m, poses[3], 0.04)]
    assert plain.weights[fourth].sum() < 0.125


def test_a_mode_weighs_its_sample_count_softened_and_split_clusters_merge():
    """Two of the square room's copies: 24 samples on one, 6 on the other. The weights go as the
    counts to the power SHARE_POWER (the peaks fit alike); the first copy's samples come in two
    clusters 3 pixels apart that refine onto one peak: one mode, all 24 of its samples."""
    occ, poses = _square_room_copies()
    points = ScanPoints.from_scan(raycast(occ, poses[0]))
    model = ScanModel(occ)
    rng = np.random.default_rng(3)
    split = np.concatenate([np.full((12, 3), -1.5), np.full((12, 3), 1.5)]) * [CELL, 0.0, 0.0]  # (24, 3)
    first = poses[0] + split + rng.normal(0.0, 0.2, (24, 3)) * [CELL, CELL, 0.01]
    second = poses[1] + rng.normal(0.0, 0.2, (6, 3)) * [CELL, CELL, 0.01]
    starts = np.concatenate([first, second])
    starts[:, 2] = wrap_angle(starts[:, 2])
    unmerged = find_modes(starts, np.zeros(len(starts)))
    assert len(unmerged.weights) == 3  # the split cluster is two modes before the peaks are found
    choice = choose("posterior", starts, np.ones(len(starts), bool), model, points)
    assert len(choice.modes.weights) == 2
    assert localization_ok(choice.modes.poses[0], poses[0], 0.01)
    assert localization_ok(choice.modes.poses[1], poses[1], 0.01)
    assert (choice.modes.members[:24] == 0).all() and (choice.modes.members[24:] == 1).all()
    fit = np.exp(-np.diff(model.cost(choice.modes.poses, points)) / SCAN_TEMPERATURE)[0]  # ~1: alike
    expected = (24 / 6) ** SHARE_POWER / fit
    assert choice.modes.weights[0] / choice.modes.weights[1] == pytest.approx(expected, rel=1e-6)
    assert 1.0 < expected < 2.0  # the counts' 4 : 1, softened
    # The merged mode's spread covers both clusters (3 pixels apart) about its peak, each sample
    # weighted by its scan likelihood as in the modes' importance weights.
    w = np.exp(log_weights(model.cost(starts, points, free_for=FREE_CHECKS), np.ones(len(starts), bool)))[:24]
    centre = choice.modes.poses[0, 0]
    expected_x = np.sqrt(w @ (first[:, 0] - centre) ** 2 / w.sum())
    assert choice.modes.spreads[0, 0] == pytest.approx(expected_x, rel=1e-6)
    assert expected_x > CELL  # wider than either cluster alone (0.2 pixels)
