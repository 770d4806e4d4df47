"""Real maps: the full-resolution square agrees with MapFrame, and poses land in known free space."""

import numpy as np
import pytest
from diffnav_eval.cli import DEFAULT_MAPS_DIR
from diffnav_eval.real_maps import POSE_CLEARANCE, load_real_map, sample_poses
from scipy.spatial import cKDTree

MAPS = sorted(DEFAULT_MAPS_DIR.glob("*.yaml"))


@pytest.mark.parametrize("yaml_path", [MAPS[0], MAPS[-1]], ids=lambda p: p.stem)
def test_fine_square_matches_the_map_frame(yaml_path):
    real = load_real_map(yaml_path)
    occ, side = real.occ_map, real.fine.shape[0]
    rng = np.random.default_rng(0)
    rows, cols = rng.integers(0, occ.height, 2000), rng.integers(0, occ.width, 2000)
    metric = np.stack(  # cell centers in the map frame, meters
        [occ.origin_x + (cols + 0.5) * occ.resolution, occ.origin_y + (rows + 0.5) * occ.resolution], axis=1
    )
    norm = real.frame.to_norm(metric)
    fi = np.floor((norm[:, 1] + 1.0) / 2.0 * side).astype(int)
    fj = np.floor((norm[:, 0] + 1.0) / 2.0 * side).astype(int)
    np.testing.assert_array_equal(real.fine[fi, fj], occ.grid[rows, cols])
    assert real.fine.sum() == 4 * occ.grid.sum()  # every cell split 2 x 2, nothing lost to the padding


def test_sampled_poses_keep_clearance_in_known_free_space():
    real = load_real_map(MAPS[0])
    poses = sample_poses(real, 50, np.random.default_rng(1))
    side = real.fine.shape[0]
    obstacles = (np.argwhere(real.fine)[:, ::-1] + 0.5) * (2.0 / side) - 1.0  # (K, 2) cell centers, x y
    nearest, _ = cKDTree(obstacles).query(poses[:, :2])
    half_cell = 1.0 / side
    assert (nearest - np.sqrt(2.0) * half_cell > POSE_CLEARANCE).all()  # to the obstacle cell's area
    assert np.all(np.abs(poses[:, 2]) <= np.pi)


def test_native_poses_keep_their_margin_in_known_free_space():
    from diffnav_eval.real_maps import POSE_MARGIN, native_poses, nav2_maps

    nm = nav2_maps(MAPS[0].parent)[0]
    poses = native_poses(nm, 200, np.random.default_rng(2))
    assert nm.clearance.points_clear(poses[:, :2], POSE_MARGIN).all()
    rows, cols = nm.clearance.cell_of(poses[:, :2])
    assert nm.free[rows, cols].all()
    obstacles = (np.argwhere(nm.occ_map.grid)[:, ::-1] + 0.5) * nm.occ_map.resolution + [
        nm.occ_map.origin_x,
        nm.occ_map.origin_y,
    ]
    nearest, _ = cKDTree(obstacles).query(poses[:, :2])  # to cell centers: half a diagonal more
    assert (nearest >= POSE_MARGIN + nm.occ_map.resolution / np.sqrt(2)).all()


def test_native_evaluation_through_the_engine(tiny_models_dir, tmp_path):
    """Through the engine with untrained models: the seeded search still gives the classical answer,
    and plans start where it says (the repair, not the model, makes them clear)."""
    from diffnav_eval.real_maps import indoor_maps, localize_native, plan_native
    from diffnav_server.engine import Engine

    maps = indoor_maps((900_010,), size=(12.0, 10.0))
    engine = Engine.from_dirs(tiny_models_dir, tmp_path, batching=False)
    try:
        rng = np.random.default_rng(0)
        (loc,) = localize_native(engine, maps, 3, rng, num_samples=16, steps=2, log=lambda _: None)
        assert loc["seeded_ok"] == loc["bnb_ok"] == 1.0
        (plan,) = plan_native(
            engine, maps, 2, rng, num_samples=8, steps=2, loc_samples=16, log=lambda _: None
        )
    finally:
        engine.close()
    assert plan["plans"] == 2 and plan["start_located"] == 1.0
    assert plan["success_located"] <= plan["start_located"]
