"""Engine behaviour through its public API, on tiny exported models (tests/conftest.py)."""

import math

import numpy as np
import pytest
from diffnav_server.engine import (
    Engine,
    InvalidError,
    NotFoundError,
    Odometry,
    OverloadedError,
    Pose,
    Scan,
    TooLargeError,
)
from repo_paths import NAV2_MAPS

from diffnav.maps import OccupancyMap, from_occupancy_grid, load_ros_yaml

MAPS = NAV2_MAPS


@pytest.fixture
def make_engine(tiny_models_dir, tmp_path):
    engines = []

    def make(**limits):
        engines.append(Engine.from_dirs(tiny_models_dir, tmp_path / "data", **limits))
        return engines[-1]

    yield make
    for e in engines:
        e.close()


def _grid(shape=(61, 97), seed=0):
    rng = np.random.default_rng(seed)
    grid = np.zeros(shape, bool)
    for _ in range(6):  # a few blocks
        r, c = rng.integers(0, shape[0] - 10), rng.integers(0, shape[1] - 10)
        grid[r : r + 10, c : c + 10] = True
    return grid


def _frame(occ):
    """Center and half side of the padded square, computed here independently of diffnav.maps."""
    h, w = occ.grid.shape
    center = np.array([occ.origin_x + w * occ.resolution / 2, occ.origin_y + h * occ.resolution / 2])
    return center, max(w, h) * occ.resolution / 2


def _xy(poses):
    return np.array([[p.x, p.y, p.theta] for p in poses])


def test_metric_frames_round_trip_for_odd_origins_and_resolutions(make_engine):
    engine = make_engine()
    grid = _grid()
    a = OccupancyMap(grid, resolution=0.05, origin_x=-10.0, origin_y=-10.0)
    b = OccupancyMap(grid, resolution=0.137, origin_x=3.3, origin_y=-7.1)
    (ca, ha), (cb, hb) = _frame(a), _frame(b)
    ranges = np.random.default_rng(1).uniform(0.2, 2.0, 64)
    scan_a, scan_b = Scan(ranges), Scan(ranges * (hb / ha))  # the same scan in each map's meters
    goal_a = np.array([-8.0, -8.5, 0.7])
    goal_b = np.array([*((goal_a[:2] - ca) / ha * hb + cb), 0.7])

    def a_to_b(poses):  # (K, 3) metric in a -> metric in b
        return np.column_stack([(poses[:, :2] - ca) / ha * hb + cb, poses[:, 2]])

    la = engine.localize(a, scan_a, num_samples=16, steps=3, seed=5, return_samples=True)
    lb = engine.localize(b, scan_b, num_samples=16, steps=3, seed=5, return_samples=True)
    np.testing.assert_allclose(
        a_to_b(_xy(p for p, _ in la.samples)), _xy(p for p, _ in lb.samples), atol=1e-4 * hb
    )
    np.testing.assert_allclose(a_to_b(_xy([la.pose])), _xy([lb.pose]), atol=1e-4 * hb)
    pa = engine.plan(a, scan_a, Pose(*goal_a), num_samples=8, steps=3, seed=6)
    pb = engine.plan(b, scan_b, Pose(*goal_b), num_samples=8, steps=3, seed=6)
    np.testing.assert_allclose(a_to_b(_xy(pa.path)), _xy(pb.path), atol=1e-4 * hb)
    assert pa.path[0] == pa.start and all(-math.pi < p.theta <= math.pi for p in pa.path)


def test_map_server_file_and_occupancy_grid_are_the_same_map(make_engine):
    engine = make_engine()
    ros = load_ros_yaml(f"{MAPS}/tb3_sandbox.yaml")
    data = np.where(ros.grid, 100, 0)
    data[~ros.grid & (np.arange(ros.grid.size).reshape(ros.grid.shape) % 7 == 0)] = -1  # unknown is free
    grid = from_occupancy_grid(ros.width, ros.height, 0.05, -10.0, -10.0, data.ravel().tolist())
    a, b = engine.put_map(ros), engine.put_map(grid)
    assert a == b and a.map_id == ros.content_id() and (a.width, a.height) == (384, 384)
    scan = Scan(np.random.default_rng(2).uniform(0.3, 4.0, 90))
    r1 = engine.plan(a.map_id, scan, Pose(1.0, 1.0, 0.0), num_samples=8, steps=2, seed=3)
    r2 = engine.plan(grid, scan, Pose(1.0, 1.0, 0.0), num_samples=8, steps=2, seed=3)  # inline map
    assert r1.path == r2.path and r1.collision_free == r2.collision_free


def test_collision_free_is_checked_on_the_posted_map_at_full_resolution(make_engine):
    engine = make_engine()
    occ = OccupancyMap(_grid((200, 130), seed=4), resolution=0.03, origin_x=1.7, origin_y=-2.2)
    scan = Scan(np.full(64, 0.8))
    seen = set()
    for seed in range(12):
        result = engine.plan(occ, scan, Pose(3.0, 0.5, 0.0), num_samples=1, steps=2, seed=seed)  # no choice
        path = _xy(result.path)
        # Independent check: points every 1/8 cell along each segment, looked up in the grid.
        t = np.linspace(0, 1, 400)[:, None]
        pts = np.concatenate([p + t * (q - p) for p, q in zip(path[:-1, :2], path[1:, :2], strict=True)])
        col = np.floor((pts[:, 0] - 1.7) / 0.03).astype(int)
        row = np.floor((pts[:, 1] + 2.2) / 0.03).astype(int)
        inside = (row >= 0) & (row < 200) & (col >= 0) & (col < 130)
        hits = occ.grid[row[inside], col[inside]].any()
        assert result.collision_free == (not hits), seed
        seen.add(result.collision_free)
    assert True in seen  # blocked samples are repaired on the posted grid (diffnav.footprint)


def test_robot_radius_keeps_the_path_clear_or_says_it_does_not(make_engine):
    """v1.1 robot_radius: a path said collision_free keeps the radius from every obstacle cell's square
    (brute force over the cells); the radius is checked."""
    engine = make_engine()
    occ = OccupancyMap(_grid((120, 100), seed=4), resolution=0.05, origin_x=0.0, origin_y=0.0)
    rows, cols = np.nonzero(occ.grid)
    lo = np.stack([cols * 0.05, rows * 0.05], axis=1)  # (K, 2) lower-left corners of obstacle cells
    radius, seen = 0.12, set()
    for seed in range(6):
        result = engine.plan(
            occ, Scan(np.full(64, 0.8)), Pose(2.5, 3.0, 0.0), 4, 2, seed=seed, robot_radius=radius
        )
        path = _xy(result.path)[:, :2]
        t = np.linspace(0, 1, 60)[:, None]
        pts = np.concatenate([p + t * (q - p) for p, q in zip(path[:-1], path[1:], strict=True)])  # (P, 2)
        gap = np.maximum(
            np.maximum(lo[None] - pts[:, None], pts[:, None] - (lo[None] + 0.05)), 0.0
        )  # (P, K, 2)
        clearance = np.sqrt((gap**2).sum(axis=-1)).min()
        if result.collision_free:
            assert clearance >= radius - 1e-9, (seed, clearance)
        seen.add(result.collision_free)
    assert True in seen
    for bad in (-0.1, float("nan"), 1e6):
        with pytest.raises(InvalidError):
            engine.plan(occ, Scan(np.full(64, 0.8)), Pose(2.5, 3.0, 0.0), 2, 1, robot_radius=bad)


def test_scans_are_resampled_by_angle(make_engine):
    engine = make_engine()
    occ = OccupancyMap(_grid(), resolution=0.05, origin_x=0.0, origin_y=0.0)
    ranges = np.random.default_rng(7).uniform(0.2, 2.0, 64)
    ranges[[3, 40]] = np.nan  # no hit
    base = engine.localize(occ, Scan(ranges), num_samples=8, steps=2, seed=1, return_samples=True)

    def same(scan):
        r = engine.localize(occ, scan, num_samples=8, steps=2, seed=1, return_samples=True)
        return r.samples == base.samples

    interleaved = np.empty(128)
    interleaved[0::2], interleaved[1::2] = ranges, 9.0  # the odd rays fall between the model's rays
    assert same(Scan(interleaved))
    assert same(Scan(np.roll(ranges, 32), angle_min=-math.pi))  # rays start behind the robot
    assert same(Scan(ranges[::-1].copy(), angle_min=2 * math.pi * 63 / 64, angle_increment=-2 * math.pi / 64))
    capped = np.where(np.isnan(ranges), 50.0, ranges)
    assert same(Scan(capped, range_max=50.0))  # >= range_max is no hit
    assert not same(Scan(np.roll(ranges, 1)))
    with pytest.raises(InvalidError, match="full circle"):
        engine.localize(occ, Scan(ranges[:48], angle_increment=2 * math.pi / 64))


def test_seeds_localizers_and_kinds(make_engine):
    engine = make_engine()
    occ = OccupancyMap(_grid(), resolution=0.05, origin_x=0.0, origin_y=0.0)
    scan = Scan(np.full(64, 1.0))
    r1 = engine.localize(occ, scan, num_samples=8, steps=2, seed=11)
    r2 = engine.localize(occ, scan, num_samples=8, steps=2, seed=11)
    r3 = engine.localize(occ, scan, num_samples=8, steps=2, seed=12)
    assert r1.pose == r2.pose != r3.pose and r1.model == "localizer@test" and r1.samples is None
    joint = engine.localize(occ, scan, num_samples=8, steps=2, seed=11, model="joint")
    assert joint.model == "joint@test"
    with pytest.raises(InvalidError, match="cannot plan"):
        engine.plan(occ, scan, Pose(1, 1, 0), model="localizer")
    kw = dict(num_samples=3, steps=2, seed=1, return_candidates=True)
    plan = engine.plan(occ, scan, Pose(1, 1, 0), selection="kde", **kw)  # the paper's rule: a sample's start
    assert plan.model == "joint@test" and len(plan.candidates) == 3
    assert plan.path[0] == plan.start and plan.start in [c[0] for c in plan.candidates]


def test_bad_input_raises_clear_errors(make_engine):
    engine = make_engine(max_samples=100, max_steps=20, max_map_side=300)
    occ = OccupancyMap(_grid(), resolution=0.05, origin_x=0.0, origin_y=0.0)
    map_id = engine.put_map(occ).map_id
    scan = Scan(np.full(64, 1.0))
    cases = [
        (InvalidError, lambda: engine.localize(map_id, scan, num_samples=0)),
        (InvalidError, lambda: engine.localize(map_id, scan, num_samples=101)),
        (InvalidError, lambda: engine.localize(map_id, scan, steps=21)),
        (InvalidError, lambda: engine.localize(map_id, scan, steps=2.5)),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.full(64, np.inf)))),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.full(64, -1.0)))),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.ones((8, 8))))),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.ones(64), angle_increment=0.0))),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.ones(64), angle_min=np.nan))),
        (InvalidError, lambda: engine.plan(map_id, scan, Pose(np.nan, 0, 0))),
        (InvalidError, lambda: engine.plan(map_id, scan, "north")),
        (InvalidError, lambda: engine.localize(map_id, scan, seed=-1)),
        (InvalidError, lambda: engine.localize(map_id, scan, seed="7")),
        (InvalidError, lambda: engine.localize(map_id, Scan(["far"] * 64))),
        (InvalidError, lambda: engine.localize(map_id, Scan(np.ones(64), range_max=np.nan))),
        (InvalidError, lambda: engine.localize(occ.grid, scan)),
        (NotFoundError, lambda: engine.localize("0" * 64, scan)),
        (NotFoundError, lambda: engine.plan(map_id, scan, Pose(0, 0, 0), model="nope")),
        (NotFoundError, lambda: engine.replan("nope", scan)),
        (NotFoundError, lambda: engine.get_map("nope")),
        (TooLargeError, lambda: engine.put_map(OccupancyMap(np.zeros((10, 301), bool), 0.05, 0.0, 0.0))),
    ]
    assert engine.localize(map_id, Scan([None] * 64), num_samples=2, steps=1, seed=0).pose  # null = no hit
    for error, call in cases:
        with pytest.raises(error) as info:
            call()
        assert info.value.http_status == {InvalidError: 422, NotFoundError: 404, TooLargeError: 413}[error]
        assert info.value.message


def test_cache_restart_and_torn_files(make_engine, tmp_path):
    engine = make_engine(cache_bytes=60_000)  # the tiny models' encodings: ~8 kB and ~12 kB per map
    maps = [engine.put_map(OccupancyMap(_grid(seed=s), 0.05, 0.0, 0.0)).map_id for s in range(4)]
    scan = Scan(np.full(64, 1.0))
    # "kde": the joint model's own encoding only (no localizer stage: that encodes the map too)
    first = engine.plan(maps[0], scan, Pose(1, 1, 0), num_samples=4, steps=2, seed=0, selection="kde")
    engine.plan(maps[0], scan, Pose(1, 1, 0), num_samples=4, steps=2, seed=0, selection="kde")
    s = engine.stats()["map_cache"]
    assert (s["hits"], s["misses"]) == (1, 1)
    for map_id in maps:
        engine.localize(map_id, scan, num_samples=4, steps=2, seed=0)
        engine.plan(map_id, scan, Pose(1, 1, 0), num_samples=4, steps=2, seed=0)
    s = engine.stats()["map_cache"]
    assert s["evictions"] > 0 and s["bytes"] <= 60_000
    path = tmp_path / "data" / "maps" / f"{maps[1]}.map"
    path.write_bytes(path.read_bytes()[:50])
    restarted = make_engine()
    again = restarted.plan(maps[0], scan, Pose(1, 1, 0), num_samples=4, steps=2, seed=0, selection="kde")
    assert again.path == first.path
    with pytest.raises(NotFoundError):
        restarted.get_map(maps[1])
    restarted.delete_map(maps[0])
    with pytest.raises(NotFoundError):
        restarted.plan(maps[0], scan, Pose(1, 1, 0))


def test_replanning_sessions(make_engine):
    engine = make_engine(max_sessions=2, session_idle_s=0.5, jump_threshold=10.0)
    now = [0.0]
    engine.sessions.clock = lambda: now[0]  # idle time is the test's, not the (loaded) machine's
    empty = OccupancyMap(np.zeros((64, 64), bool), resolution=0.1, origin_x=0.0, origin_y=0.0)
    map_id = engine.put_map(empty).map_id
    scan = Scan(np.full(64, np.nan))
    sid, opening = engine.open_session(map_id, scan, Pose(5.0, 5.0, 0.0), num_samples=8, steps=3, seed=2)
    prev = opening.start
    odo = Odometry(1.2, 0.0, 0.3)  # 1.2 m ahead in the robot's frame, turning left
    predicted = np.array([prev.x + 1.2 * math.cos(prev.theta), prev.y + 1.2 * math.sin(prev.theta)])
    r1 = engine.replan(sid, scan, odo)
    assert (r1.seq, r1.warm_start) == (1, True) and r1.path[0] == r1.start
    start = np.array([r1.start.x, r1.start.y])
    assert np.linalg.norm(start - predicted) < np.linalg.norm(start - [prev.x, prev.y])
    assert engine.replan(sid, scan).seq == 2
    sid2, _ = engine.open_session(map_id, scan, Pose(1.0, 1.0, 0.0), num_samples=2, steps=2)
    with pytest.raises(OverloadedError) as full:
        engine.open_session(map_id, scan, Pose(1.0, 1.0, 0.0), num_samples=2, steps=2)
    assert full.value.http_status == 429 and full.value.retry_after > 0
    engine.close_session(sid2)
    with pytest.raises(NotFoundError):
        engine.replan(sid2, scan)
    now[0] += 0.6
    with pytest.raises(NotFoundError):  # expired
        engine.replan(sid, scan)
    assert engine.stats()["sessions"]["expired"] == 1
    # Every warm start "jumps", but the (empty) scan fits the odometry prediction: still tracked,
    # from the prediction itself (the robot does not teleport).
    jumpy = make_engine(jump_threshold=0.0)
    sid, opened = jumpy.open_session(map_id, scan, Pose(5.0, 5.0, 0.0), num_samples=4, steps=2, seed=1)
    answer = jumpy.replan(sid, scan, odo)
    assert (answer.warm_start, answer.relocalized) == (True, False)
    s0 = opened.start
    predicted = [s0.x + 1.2 * math.cos(s0.theta), s0.y + 1.2 * math.sin(s0.theta)]
    assert np.hypot(answer.start.x - predicted[0], answer.start.y - predicted[1]) < 1e-6
    assert jumpy.stats()["requests"]["replan_fallbacks"] == 0
    # And when the scan fits nothing (a negative bound), the session relocalizes: a full plan.
    strict = make_engine(jump_threshold=0.0, track_cost=-1.0)
    sid, _ = strict.open_session(map_id, scan, Pose(5.0, 5.0, 0.0), num_samples=4, steps=2, seed=1)
    answer = strict.replan(sid, scan, odo)
    assert (answer.warm_start, answer.relocalized) == (False, True)
    assert strict.stats()["requests"]["replan_fallbacks"] == 1


def test_scan_selection_picks_the_sample_the_scan_fits_best(make_engine):
    from diffnav.diffusion import path_collides_raster
    from diffnav.diffusion.posterior import choose
    from diffnav.maps import MapFrame, resample_to_raster
    from diffnav.scan_model import ScanModel, ScanPoints
    from diffnav.sim.lidar import raycast

    engine = make_engine()
    occ = OccupancyMap(_grid(shape=(64, 64), seed=3), resolution=0.05, origin_x=-1.0, origin_y=2.0)
    frame = MapFrame.of(occ)
    raster, _ = resample_to_raster(occ, 64)  # 64 x 64 already: the raster is the grid
    truth = np.array([0.1, -0.2, 0.7])  # normalized
    assert not raster[int((truth[1] + 1) * 32), int((truth[0] + 1) * 32)]
    ranges_n = raycast(raster, truth[None])[0]  # (64,), inf = no hit
    scan = Scan([None if not np.isfinite(r) else float(frame.range_to_metric(r)) for r in ranges_n])
    kw = dict(num_samples=32, steps=2, seed=5, return_samples=True)
    kde = engine.localize(occ, scan, **kw)
    best = engine.localize(occ, scan, selection="scan", **kw)
    assert best.samples == kde.samples  # the same draws, another rule
    samples = frame.to_norm(np.array([[p.x, p.y, p.theta] for p, _ in best.samples]))  # (32, 3)
    costs = ScanModel(raster).cost(samples, ScanPoints.from_scan(ranges_n))
    valid = ~path_collides_raster(samples[:, None], raster)
    # The rule on the returned samples: within the heaviest pose mode, the sample the scan fits best.
    modes = choose("scan", samples, valid, ScanModel(raster), ScanPoints.from_scan(ranges_n)).modes
    top = valid & (modes.members == 0)
    chosen = np.flatnonzero(top)[np.argmin(costs[top])]
    assert _xy([best.pose])[0] == pytest.approx(_xy([best.samples[chosen][0]])[0])
    assert best.modes[0].weight == pytest.approx(modes.weights[0], abs=1e-6)
    plan = engine.plan(occ, scan, Pose(0.5, 3.5, 0.0), num_samples=8, steps=2, seed=1, selection="scan")
    assert len(plan.path) == 32 and engine.stats()["scan_model_cache"]["entries"] == 1  # one per raster
    with pytest.raises(InvalidError, match="selection"):
        engine.localize(occ, scan, selection="best")


@pytest.mark.parametrize(
    "stochastic", [{"churn": 40.0, "churn_sigma_min": 0.05}, {"sde_eta": 1.0}], ids=["churn", "sde"]
)
def test_stochastic_sampling_applies_from_the_bundles_min_steps_and_stays_seeded(
    tiny_models, tmp_path, stochastic
):
    from diffnav_export.bundle import export_bundle

    churn = {"sampler": stochastic | {"stochastic_min_steps": 3}}
    export_bundle(tiny_models["joint"], {}, tmp_path / "m" / "plain", name="plain", version="1", default=True)
    export_bundle(tiny_models["joint"], churn, tmp_path / "m" / "churn", name="churn", version="1")
    engine = Engine.from_dirs(tmp_path / "m", tmp_path / "data")
    occ = OccupancyMap(_grid(), resolution=0.05, origin_x=0.0, origin_y=0.0)
    scan, goal = Scan(np.full(64, 1.0)), Pose(1.0, 1.0, 0.0)

    def path(model, steps, seed=3):
        return _xy(engine.plan(occ, scan, goal, num_samples=4, steps=steps, seed=seed, model=model).path)

    np.testing.assert_array_equal(path("churn@1", 2), path("plain@1", 2))  # below min steps: the ODE
    assert np.abs(path("churn@1", 4) - path("plain@1", 4)).max() > 1e-3
    np.testing.assert_array_equal(path("churn@1", 4), path("churn@1", 4))
    engine.close()
