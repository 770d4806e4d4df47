"""examples/robot_loop.py, the robot example the README shows, against a live server's gRPC stream."""

import importlib.util

from PIL import Image
from repo_paths import REPO


def _example():
    spec = importlib.util.spec_from_file_location("robot_loop", REPO / "examples" / "robot_loop.py")
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def test_the_robot_example_drives_a_session_and_draws_it(server, tmp_path, capsys):
    out = tmp_path / "run.png"
    code = _example().main(["--grpc", server.grpc, "--max-replans", "4", "--out", str(out)])
    printed = capsys.readouterr().out
    assert printed.startswith("opened: start Pose(")
    assert printed.count("m to go") == 5  # the opening answer and four replans, in order
    assert code in (0, 1) and (("arrived" in printed) == (code == 0))  # tiny random models rarely arrive
    with Image.open(out) as image:
        assert image.format == "PNG" and min(image.size) >= 400


def test_the_example_simulator_casts_the_contract_lidar():
    """cast_scan (the example's LIDAR): an empty map hits nothing; a wall at x = 1 m is hit at 1 m ahead."""
    import numpy as np
    from diffnav_client.maps import cast_scan

    grid = np.zeros((40, 40), bool)
    assert all(r is None for r in cast_scan(grid, 0.1, (2.0, 2.0, 0.0)))
    grid[:, 30:] = True  # obstacle cells from x = 3.0 m on
    ranges = cast_scan(grid, 0.1, (2.0, 2.0, 0.0), num_rays=4)
    assert abs(ranges[0] - 1.0) <= 0.025 and ranges[2] is None  # ahead: the wall; behind: off the map
    assert cast_scan(grid, 0.1, (2.0, 2.0, 0.0), num_rays=4, range_max=0.5)[0] is None
