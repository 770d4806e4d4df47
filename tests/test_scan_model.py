"""The LIDAR measurement model against brute force and hand-computed costs."""

import numpy as np
import pytest

from diffnav.constants import CELL, NUM_RAYS, RAY_ANGLES
from diffnav.scan_model import MAX_RANGE, LikelihoodField, ScanModel, ScanModelConfig, ScanPoints
from diffnav.sim.lidar import raycast
from diffnav.sim.worlds import rasterize, sample_world


def brute_force_distance(occ, points):
    """Exact distance from points to the union of occupied cells (squares), by enumeration,
    and whether each point lies inside an occupied cell."""
    rows, cols = np.nonzero(occ)
    lo = np.stack([-1 + cols * CELL, -1 + rows * CELL], -1)  # (C, 2)
    hi = lo + CELL
    gap = np.maximum(np.maximum(lo[None] - points[:, None], points[:, None] - hi[None]), 0.0)  # (P, C, 2)
    outside = np.linalg.norm(gap, axis=-1).min(axis=1)  # (P,)
    inside_cell = (points[:, None] >= lo[None]).all(-1) & (points[:, None] < hi[None]).all(-1)  # (P, C)
    return outside, inside_cell.any(axis=1)


def test_likelihood_field_matches_brute_force_distance():
    rng = np.random.default_rng(0)
    occ = rasterize(sample_world("circles", rng))
    field = LikelihoodField(occ, upsample=4)
    points = rng.uniform(-1.0, 1.0, (400, 2))
    exact, inside = brute_force_distance(occ, points)
    values = field(points)
    free = ~inside
    # Bilinear interpolation between fine-cell centers: error below one fine step (CELL / 4).
    assert np.abs(values[free] - exact[free]).max() <= CELL / 4 + 1e-9
    assert (values[inside] <= CELL / 4).all()


@pytest.mark.parametrize("shape", [(64, 64), (37, 90)])  # the model's raster; a real map's own grid
def test_likelihood_field_equals_scipy_bilinear_inside_outside_and_on_the_edges(shape):
    from scipy import ndimage

    rng = np.random.default_rng(3)
    field = LikelihoodField(rng.random(shape) < 0.1, upsample=4 if shape[0] == shape[1] else 1)
    rows, cols = field.values.shape

    def frame(index):  # fine-cell index -> the normalized coordinate of its center
        return (np.asarray(index, np.float64) - field.margin + 0.5) * field.step - 1.0

    near = [0.0, 0.5, -0.25, 1e-9]  # on, inside and outside the outermost centers
    xs = frame([*near, *(cols - 1 - np.array(near))])
    ys = frame([*near, *(rows - 1 - np.array(near))])
    span = frame([-5, max(rows, cols) + 5])
    points = np.concatenate(
        [rng.uniform(span[0], span[1], (3000, 2)), np.stack(np.meshgrid(xs, ys), -1).reshape(-1, 2)]
    )
    col = (points[:, 0] + 1.0) / field.step + field.margin - 0.5
    row = (points[:, 1] + 1.0) / field.step + field.margin - 0.5
    expected = ndimage.map_coordinates(
        field.values.astype(np.float64), np.stack([row, col]), order=1, mode="constant", cval=field.saturation
    )
    np.testing.assert_allclose(field(points), expected, rtol=0, atol=1e-7)  # gathered (GATHER_POINTS)
    each = np.concatenate([field(part) for part in np.array_split(points, 100)])  # ~30 points a call: scipy's
    np.testing.assert_allclose(each, expected, rtol=0, atol=1e-7)
    with np.errstate(invalid="ignore"):  # no pose (the cost masks it): the saturation, no crash
        assert field(np.array([[np.nan, 0.0]]))[0] == field.saturation


def test_scan_points_match_a_per_ray_loop():
    rng = np.random.default_rng(1)
    scan = rng.uniform(0.05, 1.5, NUM_RAYS)
    scan[::7] = np.inf
    config = ScanModelConfig()
    pts = ScanPoints.from_scan(scan, config=config)
    step, margin = config.free_step * CELL, config.free_margin * CELL
    angles, ranges = [], []
    for a, r in zip(RAY_ANGLES, scan, strict=True):
        t = np.arange(step, r - margin if np.isfinite(r) else MAX_RANGE, step)
        angles += [a] * len(t)
        ranges += list(t)
    np.testing.assert_allclose(pts.free_angle, angles)
    np.testing.assert_allclose(pts.free_range, ranges, rtol=1e-12)
    assert len(pts.hit_range) == np.isfinite(scan).sum()
    with pytest.raises(ValueError, match="NaN"):
        ScanPoints.from_scan(np.full(NUM_RAYS, np.nan))


def test_endpoints_match_per_ray_trigonometry():
    """The rays as complex offsets rotated by the heading (ScanPoints.hit_rays, endpoints) land
    where (x + r cos(phi + a), y + r sin(phi + a)) says, for one scan and for stacked scans."""
    from diffnav.scan_model import endpoints

    def by_trigonometry(poses, angle, dist):  # (S, 3), (K,) or (S, K) -> (S, K, 2)
        theta = poses[:, 2:3] + angle
        return np.stack([poses[:, :1] + dist * np.cos(theta), poses[:, 1:2] + dist * np.sin(theta)], -1)

    rng = np.random.default_rng(3)
    scan = rng.uniform(0.05, 1.5, NUM_RAYS)
    scan[::5] = np.inf
    pts = ScanPoints.from_scan(scan)
    poses = np.column_stack([rng.normal(0, 0.5, (4, 2)), rng.uniform(-4, 4, 4), np.ones(4)])[:, :3]  # strided
    stacked = ScanPoints.stacked([pts, ScanPoints.from_scan(scan[::-1])], 2)  # (4, K) rays, padded
    for p in (pts, stacked):
        for got, angle, dist in (
            (endpoints(poses, p.hit_rays), p.hit_angle, p.hit_range),
            (endpoints(poses, p.free_rays), p.free_angle, p.free_range),
        ):
            np.testing.assert_allclose(got, by_trigonometry(poses, angle, dist), rtol=0, atol=1e-12)


def test_refine_batch_reaches_the_minimum_scipy_finds():
    """The batched Levenberg-Marquardt and scipy's trust-region least squares (refine_pose) on the
    same soft-L1 objective end at the same pose from the same start, pose by pose in one batch."""
    from diffnav.scan_refine import refine_batch, refine_pose

    rng = np.random.default_rng(5)
    occ = rasterize(sample_world("rects", rng))
    model = ScanModel(occ)
    free = np.argwhere(~occ)[rng.choice(int((~occ).sum()), 4, replace=False)]
    truths = np.column_stack([-1 + (free[:, ::-1] + 0.5) * CELL, rng.uniform(-3, 3, 4)])  # (x, y, phi)
    for truth in truths:
        pts = ScanPoints.from_scan(raycast(occ, truth))
        if len(pts.hit_range) < 8:
            continue
        starts = truth + rng.normal(0.0, 1.0, (3, 3)) * [0.7 * CELL, 0.7 * CELL, 0.02]
        batch = refine_batch(model.field, starts, pts.hit_rays, 2 * CELL, steps=40)
        for start, got in zip(starts, batch, strict=True):
            expected = refine_pose(model.field, start, pts.hit_angle, pts.hit_range, 2 * CELL, max_steps=200)
            np.testing.assert_allclose(got[:2], expected[:2], rtol=0, atol=0.05 * CELL)
            assert abs(np.angle(np.exp(1j * (got[2] - expected[2])))) < 2e-3


def test_cost_of_one_ray_by_hand():
    occ = np.zeros((64, 64), bool)
    occ[32, 41] = True  # the cell x in [0.28125, 0.3125), y in [0, 0.03125)
    model = ScanModel(occ)
    scan = np.full(NUM_RAYS, np.inf)
    pose = np.array([[0.0, CELL / 2, 0.0]])  # ray 0 runs along +x through the cell's middle
    scan[0] = 0.28125  # the true range: entry at the cell's left edge
    pts = ScanPoints.from_scan(scan)
    # The endpoint lies on the cell's edge (cost 0); ray 0's free checks stop before it, and every
    # miss is free: the whole cost is 0.
    assert model.cost(pose, pts)[0] == pytest.approx(0.0, abs=1e-6)
    scan[0] = 0.28125 - 1.0 * CELL  # one pixel short: (1 / hit_clip)^2 = 0.25 for the endpoint
    assert model.cost(pose, ScanPoints.from_scan(scan))[0] == pytest.approx(0.25, abs=0.02)
    # A miss along ray 0 crosses the cell: each free check (every 3 px) inside it costs free_weight.
    scan[0] = np.inf
    t = np.arange(1, int(MAX_RANGE / (3 * CELL)) + 1) * 3 * CELL
    crossings = ((t >= 0.28125) & (t < 0.28125 + CELL)).sum()
    assert crossings == 1  # the check at 3 * 3 px
    assert model.cost(pose, ScanPoints.from_scan(scan))[0] == pytest.approx(0.5 * crossings)
    # A robot inside the cell is ruled out; a non-finite pose is infinitely bad.
    inside = np.array([[0.29, 0.01, 0.0], [np.nan, 0.0, 0.0]])
    cost = model.cost(inside, ScanPoints.from_scan(scan))
    assert cost[0] >= ScanModelConfig().start_weight and cost[1] == np.inf


def test_true_pose_of_a_raycast_scan_beats_perturbed_poses():
    rng = np.random.default_rng(2)
    for _ in range(5):
        occ = rasterize(sample_world("circles", rng))
        free = np.argwhere(~occ)
        i, j = free[rng.integers(len(free))]
        pose = np.array([-1 + (j + 0.5) * CELL, -1 + (i + 0.5) * CELL, rng.uniform(-np.pi, np.pi)])
        scan = raycast(occ, pose[None])[0]
        if not np.isfinite(scan).any():
            continue
        model = ScanModel(occ)
        pts = ScanPoints.from_scan(scan)
        shifts = np.array([[3 * CELL, 0, 0], [0, -3 * CELL, 0], [0, 0, 0.3], [-2 * CELL, 2 * CELL, -0.2]])
        costs = model.cost(np.vstack([pose, pose + shifts]), pts)
        assert costs[0] < 0.05 * len(pts.hit_range)  # exact ranges end on cell edges
        assert (costs[1:] > costs[0]).all()


def test_a_prior_alone_gives_its_mean():
    """On a flat field the scan says nothing: the MAP of refine_batch is the prior's mean."""
    from diffnav.scan_refine import prior_term, refine_batch

    flat = lambda points: np.zeros(points.shape[:-1])  # noqa: E731
    poses = np.array([[0.1, -0.2, 3.0], [0.0, 0.3, -3.1]])
    mean = np.array([[0.12, -0.25, -3.1], [0.05, 0.3, 3.05]])  # headings across the wrap
    rays = 0.3 * np.exp(1j * np.linspace(0.0, 2.0 * np.pi, 8, endpoint=False))  # 8 hits at 0.3
    out = refine_batch(flat, poses, rays, 2 * CELL, steps=6, prior=(mean, np.array([30.0, 30.0, 5.0])))
    np.testing.assert_allclose(prior_term(out, (mean, np.array([30.0, 30.0, 5.0]))), 0.0, atol=1e-12)


def test_tracking_holds_the_odometry_along_a_wall_and_follows_the_scan_across_it():
    """A robot beside one long wall sees only the wall: the scan fixes the distance to it, not the
    position along it. A start 3 pixels off along the wall and 1 across: refinement alone fixes
    only the distance; tracking with the odometry as the prior fixes both."""
    occ = np.zeros((64, 64), bool)
    occ[:, 40:] = True  # one side of the map solid: a wall along y at x = 0.25
    truth = np.array([0.0, 0.1, 0.0])
    points = ScanPoints.from_scan(raycast(occ, truth))
    model = ScanModel(occ)
    drifted = truth + [CELL, 3 * CELL, 0.0]
    refined, _ = model.refine(drifted, points)
    assert abs(refined[0] - truth[0]) < 0.3 * CELL and abs(refined[1] - truth[1]) > 1.5 * CELL  # y unseen
    prior = (truth + [0.0, 0.2 * CELL, 0.0], 1.0 / np.array([0.5 * CELL, 0.5 * CELL, 0.03]))  # odometry
    (tracked,), (cost,) = model.track(
        np.stack([drifted, prior[0]])[None], tuple(a[None] for a in prior), [points]
    )
    assert abs(tracked[0] - truth[0]) < 0.3 * CELL and abs(tracked[1] - truth[1]) < 0.5 * CELL
    assert cost == pytest.approx(model.cost(tracked[None], points)[0])


def test_tracking_robots_together_equals_tracking_each_alone():
    """Robots on one map tracked in one pass (their scans, of different lengths, stacked and
    padded) get what each gets alone; the stacked scan cost equals each scan's own."""
    rng = np.random.default_rng(4)
    occ = rasterize(sample_world("circles", rng))
    model = ScanModel(occ)
    free = np.argwhere(~occ)[rng.choice(int((~occ).sum()), 6, replace=False)]
    truths = np.column_stack(
        [-1 + (free[:, 1] + 0.5) * CELL, -1 + (free[:, 0] + 0.5) * CELL, rng.uniform(-3, 3, 6)]
    )
    scans = [raycast(occ, t) for t in truths]
    for k, scan in enumerate(scans):  # a robot whose LIDAR returns less: fewer hits, fewer checks
        scan[rng.random(len(scan)) < 0.15 * k] = np.inf
    points = [ScanPoints.from_scan(scan) for scan in scans]
    assert len({len(p.hit_angle) for p in points}) > 1
    predicted = truths + rng.normal(0.0, 1.5 * CELL, truths.shape)
    candidates = np.stack([predicted + rng.normal(0.0, CELL, truths.shape), predicted], axis=1)  # (6, 2, 3)
    prior = (predicted, 1.0 / rng.uniform([0.5 * CELL, 0.5 * CELL, 0.03], [2 * CELL, 2 * CELL, 0.1], (6, 3)))
    starts, costs = model.track(candidates, prior, points)
    for k in range(6):
        alone, cost = model.track(
            candidates[k : k + 1], (prior[0][k : k + 1], prior[1][k : k + 1]), points[k : k + 1]
        )
        np.testing.assert_allclose(starts[k], alone[0], rtol=0, atol=1e-9)
        assert costs[k] == pytest.approx(cost[0], abs=1e-9)
        assert costs[k] == pytest.approx(model.cost(starts[k : k + 1], points[k])[0], abs=1e-9)
    poses = rng.normal(0.0, 0.3, (6 * 3, 3))
    stacked = model.cost(poses, ScanPoints.stacked(points, 3))
    each = np.concatenate([model.cost(poses[3 * k : 3 * k + 3], p) for k, p in enumerate(points)])
    np.testing.assert_allclose(stacked, each, rtol=0, atol=1e-12)
