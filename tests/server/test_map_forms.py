"""The two wire forms of a map decode to the same obstacle grid, row 0 at the bottom (origin y),
and a bad map is a clear 413/422 (never a crash)."""

import base64
import io

import numpy as np
import pytest
from diffnav_client.maps import occupancy_grid
from diffnav_server import schemas
from diffnav_server.engine.errors import InvalidError, TooLargeError
from diffnav_server.service import occupancy_map
from PIL import Image


def image_body(pixels: np.ndarray, fmt: str = "PPM", **fields) -> schemas.MapServerMap:
    buffer = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8), mode="L").save(buffer, format=fmt)  # PPM of an L image is a PGM
    return schemas.MapServerMap(
        image_base64=base64.b64encode(buffer.getvalue()).decode(),
        resolution=0.05,
        origin=[0.0, 0.0, 0.0],
        **fields,
    )


@pytest.fixture
def obstacles():
    rng = np.random.default_rng(0)
    grid = rng.random((7, 11)) < 0.3  # (H, W), row 0 at the bottom
    grid[0, :] = False
    grid[-1, 0] = True  # the top-left cell: the image's first pixel
    return grid


def test_grid_form_reads_rows_from_the_bottom(obstacles):
    body = schemas.OccupancyGridMap.model_validate(occupancy_grid(obstacles, 0.05))
    occ = occupancy_map(body)
    assert np.array_equal(occ.grid, obstacles)
    assert (occ.resolution, occ.origin_x, occ.origin_y) == (0.05, 0.0, 0.0)


def test_grid_threshold_and_unknown():
    body = schemas.OccupancyGridMap(
        width=4, height=1, resolution=1.0, origin=schemas.Pose(x=0, y=0), data=[-1, 49, 50, 100]
    )
    assert occupancy_map(body).grid.tolist() == [[False, False, True, True]]


@pytest.mark.parametrize("fmt", ["PPM", "PNG"])
def test_map_server_image_top_row_is_largest_y(obstacles, fmt):
    pixels = np.where(obstacles, 0, 254)[::-1]  # black = occupied, image top row first
    assert np.array_equal(occupancy_map(image_body(pixels, fmt)).grid, obstacles)
    negated = occupancy_map(image_body(255 - pixels, fmt, negate=1)).grid
    assert np.array_equal(negated, obstacles)


def test_map_server_thresholds_follow_map_server():
    # occupancy p = (255 - v) / 255: v=0 -> 1.0, v=100 -> 0.61, v=50 -> 0.80, v=254 -> 0.004
    body = image_body(np.array([[0, 100, 50, 254]]), occupied_thresh=0.65)
    assert occupancy_map(body).grid.tolist() == [[True, False, True, False]]


def test_invalid_maps_are_refused():
    origin = schemas.Pose(x=0, y=0)
    with pytest.raises(InvalidError, match="width\\*height"):
        occupancy_map(
            schemas.OccupancyGridMap(width=2, height=2, resolution=1.0, origin=origin, data=[0] * 3)
        )
    with pytest.raises(InvalidError, match="-1..100"):
        occupancy_map(schemas.OccupancyGridMap(width=1, height=1, resolution=1.0, origin=origin, data=[101]))
    with pytest.raises(InvalidError, match="theta"):
        occupancy_map(
            schemas.OccupancyGridMap(
                width=1, height=1, resolution=1.0, origin=schemas.Pose(x=0, y=0, theta=0.1), data=[0]
            )
        )
    not_an_image = schemas.MapServerMap(
        image_base64=base64.b64encode(b"hello").decode(), resolution=1.0, origin=[0, 0, 0]
    )
    with pytest.raises(InvalidError, match="PGM or PNG"):
        occupancy_map(not_an_image)
    not_base64 = schemas.MapServerMap(image_base64="***", resolution=1.0, origin=[0, 0, 0])
    with pytest.raises(InvalidError):
        occupancy_map(not_base64)


def test_oversized_maps_are_too_large():
    with pytest.raises(TooLargeError):
        occupancy_map(image_body(np.zeros((1, 4097))))
    with pytest.raises(TooLargeError):
        occupancy_map(
            schemas.OccupancyGridMap(
                width=4097, height=1, resolution=1.0, origin=schemas.Pose(x=0, y=0), data=[0]
            )
        )
