"""Metric maps: both wire forms, orientation, content ids, frames and resampling."""

import io

import numpy as np
import pytest
from PIL import Image
from repo_paths import NAV2_MAPS

from diffnav.maps import (
    MapFrame,
    OccupancyMap,
    from_map_server,
    from_occupancy_grid,
    load_ros_yaml,
    resample_to_raster,
)

MAPS = NAV2_MAPS


def _pgm(rows: list[list[int]]) -> bytes:
    """A binary PGM (P5) written by hand, top row first as in the file."""
    height, width = len(rows), len(rows[0])
    return f"P5\n{width} {height}\n255\n".encode() + bytes(v for row in rows for v in row)


def test_pgm_top_row_is_largest_y_and_thresholds():
    # 3 rows x 4 columns; black (occupied) at the top-left, mid-gray (unknown) at the bottom-right.
    image = _pgm([[0, 254, 254, 254], [254, 254, 254, 254], [254, 254, 254, 128]])
    occ = from_map_server(image, 0.5, [1.0, 2.0, 0.0])
    assert occ.grid.shape == (3, 4)
    expected = np.zeros((3, 4), bool)
    expected[2, 0] = True  # row 2 = top = largest y, column 0 = smallest x
    np.testing.assert_array_equal(occ.grid, expected)
    negated = from_map_server(image, 0.5, [1.0, 2.0, 0.0], negate=1)
    # negate: p = v / 255, so white (254) is occupied and black and gray are not.
    np.testing.assert_array_equal(negated.grid, [[1, 1, 1, 0], [1, 1, 1, 1], [0, 1, 1, 1]])


def test_color_png_is_channel_mean():
    rgb = np.full((2, 2, 3), 255, np.uint8)
    rgb[0, 1] = [0, 0, 255]  # mean 85 -> p = 0.667 > 0.65: occupied
    rgb[1, 0] = [0, 255, 255]  # mean 170 -> p = 0.333: free
    buffer = io.BytesIO()
    Image.fromarray(rgb).save(buffer, format="PNG")
    occ = from_map_server(buffer.getvalue(), 0.1, [0.0, 0.0, 0.0])
    np.testing.assert_array_equal(occ.grid, [[False, False], [False, True]])


def test_map_server_and_occupancy_grid_give_the_same_id():
    rng = np.random.default_rng(0)
    cells = rng.random((5, 7)) < 0.3  # row 0 = bottom
    image = _pgm([[0 if c else 254 for c in row] for row in cells[::-1]])
    data = np.where(cells, 100, rng.choice([-1, 0, 10], size=cells.shape)).ravel().tolist()
    a = from_map_server(image, 0.05, [-1.5, 0.25, 0.0])
    b = from_occupancy_grid(7, 5, 0.05, -1.5, 0.25, data)
    np.testing.assert_array_equal(a.grid, cells)
    assert a.content_id() == b.content_id()
    moved = from_occupancy_grid(7, 5, 0.05, -1.5, 0.3, data)
    flipped = from_occupancy_grid(7, 5, 0.05, -1.5, 0.25, np.where(cells[::-1], 100, 0).ravel())
    assert len({a.content_id(), moved.content_id(), flipped.content_id()}) == 3


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_frame_round_trip_and_corners(seed):
    rng = np.random.default_rng(seed)
    width, height = (int(n) for n in rng.integers(3, 500, size=2))
    res = float(rng.uniform(0.013, 0.31))
    ox, oy = (float(v) for v in rng.uniform(-50, 50, size=2))
    occ = OccupancyMap(np.zeros((height, width), bool), res, ox, oy)
    frame = MapFrame.of(occ)
    poses = np.stack([rng.uniform(-100, 100, 20), rng.uniform(-100, 100, 20), rng.uniform(-3, 3, 20)], -1)
    np.testing.assert_allclose(frame.to_metric(frame.to_norm(poses)), poses, atol=1e-9)
    np.testing.assert_array_equal(frame.to_norm(poses)[:, 2], poses[:, 2])
    ranges = np.array([0.0, 1.5, np.inf])
    np.testing.assert_allclose(frame.range_to_metric(frame.range_to_norm(ranges)), ranges)
    # The map's own corners land symmetrically inside the square, the longer side on +-1.
    corners = frame.to_norm(np.array([[ox, oy], [ox + width * res, oy + height * res]]))
    side = max(width, height)
    np.testing.assert_allclose(corners[0], [-width / side, -height / side], atol=1e-9)
    np.testing.assert_allclose(corners[1], [width / side, height / side], atol=1e-9)
    # A point in source cell (i, j) lands in the raster cell that pools it.
    grid = np.zeros((height, width), bool)
    i, j = int(rng.integers(height)), int(rng.integers(width))
    grid[i, j] = True
    raster, _ = resample_to_raster(OccupancyMap(grid, res, ox, oy))
    center = frame.to_norm(np.array([ox + (j + 0.5) * res, oy + (i + 0.5) * res]))
    row, col = np.floor((center[::-1] + 1) * 32).astype(int)
    assert raster[row, col] and raster.sum() <= 4


def _pool_brute(grid: np.ndarray, size: int) -> np.ndarray:
    """Max pooling by looping over model cells and testing interval overlap."""
    height, width = grid.shape
    side = max(height, width)
    out = np.zeros((size, size), bool)
    for k in range(size):
        y0, y1 = k * side / size - (side - height) / 2, (k + 1) * side / size - (side - height) / 2
        rows = [i for i in range(height) if i < y1 and i + 1 > y0]
        for m in range(size):
            x0, x1 = m * side / size - (side - width) / 2, (m + 1) * side / size - (side - width) / 2
            cols = [j for j in range(width) if j < x1 and j + 1 > x0]
            out[k, m] = bool(rows and cols and grid[np.ix_(rows, cols)].any())
    return out


@pytest.mark.parametrize("shape", [(7, 13), (100, 37), (64, 64), (5, 5), (130, 129)])
def test_resample_is_max_pooling(shape):
    grid = np.random.default_rng(shape[0]).random(shape) < 0.02
    raster, _ = resample_to_raster(OccupancyMap(grid, 0.05, 0.0, 0.0), size=16)
    np.testing.assert_array_equal(raster, _pool_brute(grid, 16))


def test_one_cell_wall_survives_downsampling():
    grid = np.zeros((384, 384), bool)
    grid[:, 200] = True
    raster, _ = resample_to_raster(OccupancyMap(grid, 0.05, 0.0, 0.0))
    assert raster[:, 200 // 6].all() and raster.sum() == 64


def test_real_map_loads_with_its_metric_extent():
    occ = load_ros_yaml(f"{MAPS}/depot.yaml")
    assert (occ.width, occ.height, occ.resolution) == (604, 307, 0.05)
    frame = MapFrame.of(occ)
    np.testing.assert_allclose([frame.center_x, frame.center_y, frame.half_side], [15.1, 7.675, 15.1])
    # The map spans x in [0, 30.2], y in [0, 15.35]; the square pads y to [-7.425, 22.775].
    np.testing.assert_allclose(frame.to_metric(np.array([[-1, -1], [1, 1]])), [[0, -7.425], [30.2, 22.775]])
    raster, _ = resample_to_raster(occ)
    assert raster.shape == (64, 64) and raster[:15].sum() == 0 and raster[49:].sum() == 0
    assert raster[15].any() and raster[48].any()  # the map's bottom and top rows, partly covered
    sandbox = load_ros_yaml(f"{MAPS}/tb3_sandbox.yaml")
    np.testing.assert_allclose(
        MapFrame.of(sandbox).to_metric(np.array([[-1.0, -1.0], [1.0, 1.0]])), [[-10, -10], [9.2, 9.2]]
    )


@pytest.mark.parametrize(
    "call, message",
    [
        (lambda: from_map_server(b"not an image", 0.05, [0, 0, 0]), "cannot decode"),
        (lambda: from_map_server(b"P5\n4097 1\n255\n" + bytes(4097), 0.05, [0, 0, 0]), "outside"),
        (lambda: from_map_server(_pgm([[0]]), 0.05, [0, 0, 0.5]), "theta"),
        (lambda: from_map_server(_pgm([[0]]), float("nan"), [0, 0, 0]), "finite"),
        (lambda: from_map_server(_pgm([[0]]), 0.05, [0, 0]), "origin"),
        (lambda: from_occupancy_grid(2, 2, 0.0, 0, 0, [0] * 4), "resolution"),
        (lambda: from_occupancy_grid(2, 2, 0.1, 0, 0, [0] * 5), "width\\*height"),
        (lambda: from_occupancy_grid(2, 2, 0.1, 0, 0, [0, 0, 0, 101]), "-1..100"),
        (lambda: OccupancyMap(np.zeros((4097, 2), bool), 0.1, 0, 0), "outside"),
    ],
)
def test_bad_maps_raise_clear_errors(call, message):
    with pytest.raises(ValueError, match=message):
        call()


def test_yaml_with_unsupported_mode(tmp_path):
    (tmp_path / "m.pgm").write_bytes(_pgm([[0, 254]]))
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\nmode: raw\n")
    with pytest.raises(ValueError, match="mode"):
        load_ros_yaml(tmp_path / "m.yaml")
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.1\norigin: [0, 0, 0]\n")
    np.testing.assert_array_equal(load_ros_yaml(tmp_path / "m.yaml").grid, [[True, False]])
