"""Training batches: D4 augmentation against re-simulated scenes, batch layout."""

import numpy as np
import pytest

from diffnav.constants import NO_HIT_RANGE
from diffnav.sim.lidar import raycast
from diffnav.sim.worlds import World, rasterize
from diffnav.train.data import JointStream, LocalizerStream, d4_transform


@pytest.mark.parametrize("k", [0, 1, 2, 3])
@pytest.mark.parametrize("mirror", [False, True])
def test_d4_transform_equals_simulating_the_transformed_world(k, mirror):
    rng = np.random.default_rng(k + 4 * mirror)
    circles = np.concatenate([rng.uniform(-1, 1, (6, 2)), rng.uniform(0.06, 0.25, (6, 1))], 1)
    occ = rasterize(World(circles=circles))
    pose = np.array([[0.1, -0.3, 0.7]])
    scan = raycast(occ, pose)
    occ_t, pose_t, scan_t = d4_transform(occ, pose, scan, k, mirror)
    angle = k * np.pi / 2
    rot = np.array([[np.cos(angle), -np.sin(angle)], [np.sin(angle), np.cos(angle)]])
    moved = circles.copy()
    moved[:, :2] = circles[:, :2] @ rot.T
    if mirror:
        moved[:, 0] *= -1
    occ_want = rasterize(World(circles=moved))
    np.testing.assert_array_equal(occ_t, occ_want)
    np.testing.assert_allclose(raycast(occ_want, pose_t), scan_t, atol=1e-9)


def test_localizer_batch_layout():
    batch = LocalizerStream("circles", maps=3, poses_per_map=5, rng=np.random.default_rng(0)).next()
    assert batch["occupancy"].shape == (3, 1, 64, 64) and batch["x0"].shape == (15, 1, 3)
    np.testing.assert_array_equal(batch["map_index"], np.repeat(np.arange(3), 5))
    assert batch["scan"].max() <= NO_HIT_RANGE and np.isfinite(batch["scan"]).all()
    # each pose's scan is the scan of its own map (noise std 0.01)
    occ = batch["occupancy"][:, 0] > 0.5
    clean = raycast(occ, batch["x0"][:, 0].astype(np.float64), map_index=batch["map_index"])
    hit = np.isfinite(clean)
    assert np.abs(batch["scan"][hit] - clean[hit]).max() < 0.06
    assert (batch["scan"][~hit] == NO_HIT_RANGE).all()


def test_indoor_worlds_stream_in_the_same_layout_and_unknown_worlds_are_refused():
    batch = LocalizerStream("indoor", maps=2, poses_per_map=3, rng=np.random.default_rng(1)).next()
    assert batch["occupancy"].shape == (2, 1, 64, 64) and batch["x0"].shape == (6, 1, 3)
    np.testing.assert_array_equal(batch["map_index"], np.repeat(np.arange(2), 3))
    assert np.abs(batch["x0"][..., :2]).max() <= 1.0  # normalized (content: tests/sim/test_indoor.py)
    assert batch["scan"].max() <= NO_HIT_RANGE and np.isfinite(batch["scan"]).all()
    with pytest.raises(ValueError, match="unknown worlds"):
        LocalizerStream("offices", maps=1, poses_per_map=1, rng=np.random.default_rng(0))


def test_joint_batch_repeats_scenes_per_draw():
    rng = np.random.default_rng(0)
    data = {
        "occupancy": rng.random((5, 64, 64)) < 0.1,
        "path": rng.uniform(-1, 1, (5, 32, 3)).astype(np.float32),
        "goal": rng.uniform(-1, 1, (5, 3)).astype(np.float32),
        "scan_noisy": np.where(rng.random((5, 64)) < 0.3, np.inf, rng.random((5, 64))),
    }
    batch = JointStream(data, maps=4, draws=3, rng=rng, augment=False).next()
    assert batch["x0"].shape == (12, 32, 3) and batch["occupancy"].shape == (4, 1, 64, 64)
    for b in range(12):
        m = batch["map_index"][b]
        scene = next(
            i for i in range(5) if np.array_equal(data["occupancy"][i], batch["occupancy"][m, 0] > 0.5)
        )
        np.testing.assert_array_equal(batch["x0"][b], data["path"][scene])
