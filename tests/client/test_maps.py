"""ROS map files and arrays -> the API's two map forms, checked against independent readers."""

import base64

import numpy as np
import pytest
import yaml
from diffnav_client import load_ros_map, occupancy_grid
from repo_paths import NAV2_MAPS

MAPS = sorted(NAV2_MAPS.glob("*.yaml"))


@pytest.mark.parametrize("yaml_path", MAPS, ids=[p.stem for p in MAPS])
def test_load_ros_map_carries_the_yaml_and_image(yaml_path):
    meta = yaml.safe_load(yaml_path.read_text())
    body = load_ros_map(yaml_path)
    assert base64.b64decode(body["image_base64"]) == (yaml_path.parent / meta["image"]).read_bytes()
    assert body["resolution"] == pytest.approx(meta["resolution"])
    assert body["origin"] == pytest.approx(meta["origin"])
    assert body["negate"] == meta.get("negate", 0)
    for key in ("occupied_thresh", "free_thresh"):
        if key in meta:
            assert body[key] == pytest.approx(meta[key])


def test_load_ros_map_refuses_an_incomplete_yaml(tmp_path):
    (tmp_path / "m.yaml").write_text("image: m.pgm\nresolution: 0.05\n")
    with pytest.raises(ValueError, match="origin"):
        load_ros_map(tmp_path / "m.yaml")


def test_occupancy_grid_is_row_major_from_the_bottom():
    occupied = np.zeros((3, 4), dtype=bool)
    occupied[0, 3] = True  # bottom row (y = origin.y), last column
    occupied[2, 0] = True  # top row, first column
    body = occupancy_grid(occupied, 0.1, origin=(-1.0, 2.0))
    assert (body["width"], body["height"], body["resolution"]) == (4, 3, 0.1)
    assert body["origin"] == {"x": -1.0, "y": 2.0, "theta": 0.0}
    assert body["data"][3] == 100 and body["data"][2 * 4 + 0] == 100 and sum(body["data"]) == 200
    values = np.array([[-1, 0], [50, 100]])
    assert occupancy_grid(values, 1.0)["data"] == [-1, 0, 50, 100]
    with pytest.raises(ValueError):
        occupancy_grid(np.zeros(5), 1.0)
