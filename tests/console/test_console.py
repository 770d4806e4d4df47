"""The web console in headless Chromium against a real server on the bundled models: the demo draws,
the page's LIDAR matches the simulator's, uploads decode as the server decodes them, localize/plan/
sessions work from clicks, API errors show on the page, and no console error happens otherwise."""

import json
import math
import re

import httpx
import numpy as np
import pytest
from PIL import Image
from scipy.ndimage import binary_erosion, distance_transform_edt

from diffnav.maps import from_map_server, from_occupancy_grid, load_ros_yaml
from diffnav.sim.lidar import raycast
from tests.repo_paths import NAV2_MAPS, REPO

DEMO = json.loads((REPO / "server" / "console" / "demo.json").read_text())
DRAW_BOUND_MS = 30_000  # generous: the target (3 s) is measured by tests/console/bench_demo.py
FREE, HIT, UNKNOWN = 0, 1, 2  # the page's cell codes (geometry.js)
# What Chromium itself logs for every non-2xx fetch: expected only where a test provokes API errors.
HTTP_ERROR_LOG = re.compile(
    r"^console: Failed to load resource: the server responded with a status of [45]\d\d"
)


def reference_scan(grid: np.ndarray, resolution: float, origin, pose, num_rays: int = 64) -> list:
    """The simulator's raycast (normalized frame) on the map padded to a square with free cells, in
    meters; outside the map is free space, so the padding changes no ray.  (R,) None = no hit."""
    h, w = grid.shape
    side = max(h, w)
    padded = np.zeros((side, side), bool)
    padded[:h, :w] = grid
    half = side * resolution / 2
    center = np.array(origin[:2]) + half
    norm = np.array([(pose[0] - center[0]) / half, (pose[1] - center[1]) / half, pose[2]])
    angles = 2 * np.pi * np.arange(num_rays) / num_rays
    ranges = raycast(padded, norm, angles) * half
    return [None if math.isinf(r) else float(r) for r in ranges]


def assert_ranges_equal(got: list, want: list) -> None:
    assert [g is None for g in got] == [x is None for x in want]
    for g, x in zip(got, want, strict=True):
        if x is not None:
            assert g == pytest.approx(x, rel=1e-9, abs=1e-9)


def page_cells(console) -> np.ndarray:
    """The selected map's cells as the page decoded them, row 0 at the bottom.  # (H, W)"""
    flat = console.page.evaluate("() => Array.from(window.diffnavConsole.state.map.cells)")
    return np.array(flat, np.uint8).reshape(console.state("map.height"), console.state("map.width"))


def color_pixels(console, rgb, tol: int = 12) -> int:
    """How many canvas pixels have this color (what was really drawn, not what the state says)."""
    return console.page.evaluate(
        """([r, g, b, tol]) => {
            const c = document.getElementById('canvas');
            const d = c.getContext('2d').getImageData(0, 0, c.width, c.height).data;
            let n = 0;
            for (let i = 0; i < d.length; i += 4) {
                const near = Math.abs(d[i] - r) <= tol && Math.abs(d[i + 1] - g) <= tol;
                if (near && Math.abs(d[i + 2] - b) <= tol) n++;
            }
            return n;
        }""",
        [*rgb, tol],
    )


def drag_pose(console, x: float, y: float, theta: float) -> None:
    """Press at (x, y) on the map and drag 50 px along theta, as a user places a pose."""
    sx, sy = console.page.evaluate("([x, y]) => window.diffnavConsole.view.toScreen(x, y)", [x, y])
    box = console.page.locator("#canvas").bounding_box()
    mouse = console.page.mouse
    mouse.move(box["x"] + sx, box["y"] + sy)
    mouse.down()
    mouse.move(box["x"] + sx + 50 * math.cos(theta), box["y"] + sy - 50 * math.sin(theta), steps=4)
    mouse.up()


def wait_state(console, expr: str, timeout: float = 30_000) -> None:
    console.page.wait_for_function(f"() => window.diffnavConsole.state.{expr}", timeout=timeout)


def free_points(free: np.ndarray, resolution: float, origin, clearance: float, count: int, seed: int):
    """`count` cell centers at least `clearance` m from every cell not known free.  # (count, 2)"""
    far = distance_transform_edt(free) * resolution >= clearance
    rows, cols = np.nonzero(far)
    pick = np.random.default_rng(seed).choice(len(rows), count, replace=False)
    x = origin[0] + (cols[pick] + 0.5) * resolution
    y = origin[1] + (rows[pick] + 0.5) * resolution
    return np.stack([x, y], 1)


def test_demo_draws_map_samples_and_path(console):
    console.open("?demo=1")
    console.page.wait_for_selector("body[data-demo='drawn']", timeout=DRAW_BOUND_MS)
    assert console.state("timings.demo_drawn") < DRAW_BOUND_MS
    assert console.state("map.width") == DEMO["map"]["width"]
    # The page cast the scan itself: the simulator's raycast gives the same ranges.
    grid = np.array(DEMO["map"]["data"]).reshape(64, 64) >= 50
    pose = DEMO["pose"]
    origin = (DEMO["map"]["origin"]["x"], DEMO["map"]["origin"]["y"])
    want = reference_scan(grid, DEMO["map"]["resolution"], origin, (pose["x"], pose["y"], pose["theta"]))
    assert_ranges_equal(console.state("scan.ranges"), want)
    samples, est = console.state("localize.samples"), console.state("localize.pose")
    assert len(samples) == 256 and all(s["density"] >= 0 for s in samples)
    tol = 0.02 * 64 * DEMO["map"]["resolution"]  # the demo scene localizes within 2% of the map side
    assert abs(est["x"] - pose["x"]) <= tol and abs(est["y"] - pose["y"]) <= tol
    path = console.state("plan.path")
    assert len(path) >= 2 and path[0] == console.state("plan.start")
    assert math.hypot(path[-1]["x"] - DEMO["goal"]["x"], path[-1]["y"] - DEMO["goal"]["y"]) <= tol
    # Drawn, not only answered: the path's and the estimate's colors are on the canvas.
    assert color_pixels(console, (0, 184, 74)) > 200
    assert color_pixels(console, (255, 109, 0)) > 50
    text = console.page.inner_text("#results")
    assert "Localize" in text and "Plan" in text and "round trip" in text
    console.screenshot("demo.png")
    metrics = httpx.get(f"{console.url}/metrics").text
    assert 'endpoint="GET /console",status="200"' in metrics  # the page's files, counted apart
    assert console.errors == []


def test_page_lidar_matches_the_simulator(console):
    """castScan on maps of other shapes, resolutions and origins, poses inside, outside and in a wall."""
    console.open()
    rng = np.random.default_rng(3)
    for height, width, res, origin in [(64, 64, 0.05, (-1.6, -1.6)), (25, 40, 0.1, (2.0, -1.0))]:
        grid = rng.random((height, width)) < 0.08
        grid[5, 7] = True
        wall = (origin[0] + 7.5 * res, origin[1] + 5.5 * res)
        cells = [HIT if c else FREE for c in grid.reshape(-1)]
        page_map = {
            "width": width,
            "height": height,
            "resolution": res,
            "origin": {"x": origin[0], "y": origin[1]},
            "cells": cells,
        }
        poses = [(*wall, 0.3), (origin[0] - 0.7, origin[1] + 0.4 * height * res, 0.1)]  # in a wall; outside
        inside = rng.random((6, 3)) * [width * res, height * res, 6.0] + [*origin, -3.0]
        poses += [tuple(p) for p in inside]
        for pose in poses:
            got = console.page.evaluate(
                "([m, p]) => window.diffnavConsole.castScan(m, p, 64).ranges",
                [page_map, dict(zip(("x", "y", "theta"), pose, strict=True))],
            )
            assert_ranges_equal(got, reference_scan(grid, res, origin, pose))
        assert got != [None] * 64
    assert console.errors == []


def test_upload_map_server_map_then_localize_and_plan(console, console_server):
    console.open()
    yaml_path = NAV2_MAPS / "tb3_sandbox.yaml"
    console.page.click("#upload summary")
    console.page.set_input_files("#map-files", [str(yaml_path), str(NAV2_MAPS / "tb3_sandbox.pgm")])
    console.page.wait_for_function("() => document.getElementById('up-origin-x').value === '-10'")
    console.page.click("#map-upload")
    wait_state(console, "map && window.diffnavConsole.state.map.name === 'tb3_sandbox'")
    # Decoded like the server decodes map_server maps (obstacles), plus the unknown cells drawn gray.
    occ = load_ros_yaml(yaml_path)
    cells = page_cells(console)
    assert np.array_equal(cells == HIT, occ.grid)
    assert (cells == UNKNOWN).any() and (cells == FREE).any()
    map_id = console.state("map.map_id")
    assert httpx.get(f"{console_server.url}/v1/maps/{map_id}").json()["width"] == occ.width
    origin = (occ.origin_x, occ.origin_y)
    points = free_points(cells == FREE, occ.resolution, origin, 0.3, 16, seed=1)  # (16, 2)
    gaps = np.hypot(*(points[:, None] - points[None]).transpose(2, 0, 1))  # (16, 16)
    i, j = np.unravel_index(np.argmax(gaps), gaps.shape)  # the farthest pair: a path long enough to see
    (px, py), (gx, gy) = points[i], points[j]
    drag_pose(console, px, py, 0.5)
    console.page.click("button[data-tool='goal']")
    drag_pose(console, gx, gy, -2.0)
    pose, goal = console.state("pose"), console.state("goal")
    assert math.hypot(pose["x"] - px, pose["y"] - py) < 2 * occ.resolution and abs(pose["theta"] - 0.5) < 0.05
    assert math.hypot(goal["x"] - gx, goal["y"] - gy) < 2 * occ.resolution
    want = reference_scan(occ.grid, occ.resolution, origin, (pose["x"], pose["y"], pose["theta"]))
    assert_ranges_equal(console.state("scan.ranges"), want)
    # A fixed seed: on this real map the joint model sometimes puts its start beside the goal, and the
    # answer is then a short straight segment hidden under the markers (not a drawing bug).
    console.page.fill("#seed", "3")
    console.page.click("#do-localize")
    wait_state(console, "localize")
    console.page.click("#do-plan")
    wait_state(console, "plan")
    plan = console.state("plan")
    assert len(plan["path"]) >= 2 and len(plan["candidates"]) == 64
    assert len(console.state("localize.samples")) == 256
    # The page paints on its next animation frame; headless Chromium may hold that frame back until
    # something asks for one: the screenshot does, so the pixels are counted after it.
    console.screenshot("upload-plan.png")
    assert color_pixels(console, (0, 184, 74)) > 100
    assert console.errors == []


def test_upload_png_with_typed_fields(console, tmp_path):
    """A color PNG without a YAML (the fields typed in the form), not square, negated: the page
    reads gray as the mean of R, G, B like the server, and draws the map at its own resolution."""
    blocks = np.random.default_rng(2).choice([0, 128, 255], size=(5, 12))  # 10 x 10 pixel blocks
    gray = np.kron(blocks, np.ones((10, 10), int))  # (50, 120), top row first
    rgb = np.stack([gray, np.clip(gray + 40, 0, 255), np.clip(gray - 40, 0, 255)], -1)
    path = tmp_path / "blocks.png"
    Image.fromarray(rgb.astype(np.uint8), "RGB").save(path)
    fields = {
        "up-resolution": "0.1",
        "up-origin-x": "-3",
        "up-origin-y": "2.5",
        "up-occ": "0.6",
        "up-free": "0.3",
    }
    console.open()
    console.page.click("#upload summary")
    console.page.set_input_files("#map-files", str(path))
    for field, value in fields.items():
        console.page.fill(f"#{field}", value)
    console.page.select_option("#up-negate", "1")  # negated: bright is occupied
    console.page.click("#map-upload")
    wait_state(console, "map && window.diffnavConsole.state.map.name === 'blocks'")
    occ = from_map_server(path.read_bytes(), 0.1, [-3.0, 2.5, 0.0], 1, 0.6, 0.3)
    cells = page_cells(console)
    assert np.array_equal(cells == HIT, occ.grid) and (cells == UNKNOWN).any()
    assert console.state("map.origin") == {"x": -3.0, "y": 2.5} and console.state("map.resolution") == 0.1
    # Drawn at its own resolution where it lies: cells inside obstacle / unknown / free blocks show
    # their color at their centers on the canvas (most of them: grid lines cross a few).
    for code, color in ((HIT, (35, 38, 45)), (UNKNOWN, (123, 130, 144)), (FREE, (238, 240, 243))):
        rows, cols = np.nonzero(binary_erosion(cells == code, np.ones((3, 3))))
        pick = np.random.default_rng(0).choice(len(rows), 40, replace=False)
        centers = [
            [-3 + (c + 0.5) * 0.1, 2.5 + (r + 0.5) * 0.1] for r, c in zip(rows[pick], cols[pick], strict=True)
        ]
        shown = console.page.evaluate(
            """(points) => {
                const g = document.getElementById('canvas').getContext('2d');
                const view = window.diffnavConsole.view;
                const pixel = ([x, y]) => g.getImageData(...view.toScreen(x, y).map(Math.floor), 1, 1).data;
                return points.map((p) => Array.from(pixel(p)));
            }""",
            centers,
        )
        matches = sum(np.abs(np.array(px[:3]) - color).max() <= 12 for px in shown)
        assert matches >= 32, (code, shown)
    assert console.errors == []


def test_upload_occupancy_grid_json(console, console_server, tmp_path):
    """An OccupancyGrid with unknown cells: the page's cells and the server's content id agree."""
    rng = np.random.default_rng(5)
    data = rng.choice([-1, 0, 30, 50, 100], size=30 * 20).tolist()
    body = {
        "width": 30,
        "height": 20,
        "resolution": 0.2,
        "origin": {"x": 1.0, "y": -2.0, "theta": 0.0},
        "data": data,
    }
    path = tmp_path / "grid.json"
    path.write_text(json.dumps(body))
    console.open()
    console.page.click("#upload summary")
    console.page.set_input_files("#map-files", str(path))
    console.page.click("#map-upload")
    wait_state(console, "map && window.diffnavConsole.state.map.name === 'grid'")
    values = np.array(data).reshape(20, 30)
    want = np.where(values < 0, UNKNOWN, np.where(values >= 50, HIT, FREE))
    assert np.array_equal(page_cells(console), want)
    occ = from_occupancy_grid(30, 20, 0.2, 1.0, -2.0, data)
    assert console.state("map.map_id") == occ.content_id()
    posted = httpx.post(f"{console_server.url}/v1/maps", json=body).json()
    assert console.state("map.map_id") == posted["map_id"]
    # The list survives a reload (localStorage) and the map is drawn again.
    console.open()
    assert console.state("map.map_id") == occ.content_id()
    assert console.errors == []


def test_session_drives_a_simulated_robot(console, console_server):
    """Each replan: the robot drove at most one step along the answered path, the page sent that
    motion as odometry (in the robot's frame at the last call) with the scan cast where it stands."""
    console.open("?demo=1")
    console.page.wait_for_selector("body[data-demo='drawn']", timeout=DRAW_BOUND_MS)
    replans = []
    console.page.on("request", lambda r: r.url.endswith("/replan") and replans.append(r.post_data_json))
    console.page.click("#sess-open")
    wait_state(console, "session")
    console.page.fill("#sess-interval", "0")
    console.page.click("#sess-play")
    wait_state(console, "session.seq >= 10")
    console.page.click("#sess-play")  # pause
    console.page.wait_for_function("() => !window.diffnavConsole.state.session.playing")
    console.page.wait_for_function("() => document.getElementById('busy').hidden")
    session = console.state("session")
    trail = [np.array([p["x"], p["y"], p["theta"]]) for p in session["trail"]]
    assert len(trail) == len(replans) + 1 >= 11
    assert np.allclose(trail[0], [DEMO["pose"][k] for k in ("x", "y", "theta")])
    grid = np.array(DEMO["map"]["data"]).reshape(64, 64) >= 50
    for a, b, sent in zip(trail[:-1], trail[1:], replans, strict=True):
        c, s = math.cos(a[2]), math.sin(a[2])
        dx, dy = b[:2] - a[:2]
        odometry = sent["odometry"]
        assert odometry["dx"] == pytest.approx(c * dx + s * dy, abs=1e-9)
        assert odometry["dy"] == pytest.approx(-s * dx + c * dy, abs=1e-9)
        assert odometry["dtheta"] == pytest.approx(math.remainder(b[2] - a[2], 2 * math.pi), abs=1e-9)
        assert math.hypot(dx, dy) <= 0.1 + 1e-9  # one step (sess-step, 0.1 m) at most
        assert_ranges_equal(sent["scan"]["ranges"], reference_scan(grid, 0.05, (-1.6, -1.6), b))
    assert sum(math.hypot(*(b[:2] - a[:2])) for a, b in zip(trail[:-1], trail[1:], strict=True)) > 0.3
    assert session["path"][0] == session["start"]
    pose = console.state("pose")
    assert math.hypot(session["start"]["x"] - pose["x"], session["start"]["y"] - pose["y"]) < 0.1
    console.screenshot("session.png")
    console.page.click("#sess-close")
    wait_state(console, "session === null")
    console.page.wait_for_function("() => document.getElementById('busy').hidden")
    gone = httpx.post(f"{console_server.url}/v1/sessions/{session['id']}/replan", json={"scan": DEMO_SCAN})
    assert gone.status_code == 404
    assert console.errors == []


DEMO_SCAN = {"ranges": [1.0] * 64}


def error_text(console, count: int) -> str:
    console.page.wait_for_function(f"() => document.querySelectorAll('#errors .error').length >= {count}")
    return console.page.inner_text(f"#errors .error:nth-child({count})")


def test_api_errors_show_on_the_page(console, console_server):
    console.open("?demo=1")
    console.page.wait_for_selector("body[data-demo='drawn']", timeout=DRAW_BOUND_MS)
    # 422: the server's own message, as it answers the same request.
    console.page.fill("#loc-samples", "0")
    console.page.click("#do-localize")
    scan = console.state("scan")
    body = {
        "map_id": console.state("map.map_id"),
        "scan": scan,
        "num_samples": 0,
        "steps": 10,
        "seed": 0,
        "return_samples": True,
    }
    want = httpx.post(f"{console_server.url}/v1/localize", json=body).json()["error"]
    text = error_text(console, 1)
    assert "Localize failed (HTTP 422)" in text and want["code"] in text and want["message"] in text
    # 404: the map deleted behind the page's back.
    assert httpx.delete(f"{console_server.url}/v1/maps/{body['map_id']}").status_code == 204
    console.page.click("#do-plan")
    text = error_text(console, 2)
    assert "Plan failed (HTTP 404)" in text and "not_found" in text
    # 404: a session that the server no longer has.
    console.open("?demo=1")  # posts the demo map again
    console.page.wait_for_selector("body[data-demo='drawn']", timeout=DRAW_BOUND_MS)
    console.page.click("#sess-open")
    wait_state(console, "session")
    assert httpx.delete(f"{console_server.url}/v1/sessions/{console.state('session.id')}").status_code == 204
    console.page.click("#sess-step-btn")
    text = error_text(console, 1)
    assert "Replan failed (HTTP 404)" in text and "not_found" in text
    assert [e for e in console.errors if not HTTP_ERROR_LOG.match(e)] == []
    assert console.errors  # Chromium did log the provoked 4xx answers


def test_waits_for_a_server_still_loading_its_models(console):
    """A 503 (models loading) shows once, is retried after Retry-After, and goes away when ready."""
    refused = []

    def loading_once(route):
        if refused:
            return route.continue_()
        refused.append(route.request.url)
        body = {"error": {"code": "unavailable", "message": "no model loaded yet"}}
        route.fulfill(
            status=503, headers={"Retry-After": "1"}, content_type="application/json", body=json.dumps(body)
        )

    console.page.route("**/v1/models", loading_once)
    console.page.goto(f"{console.url}/console/?demo=1")
    text = error_text(console, 1)
    assert "Connecting to the server failed (HTTP 503)" in text and "no model loaded yet" in text
    console.page.wait_for_selector("body[data-demo='drawn']", timeout=DRAW_BOUND_MS)
    assert len(refused) == 1 and console.page.locator("#errors .error").count() == 0
    assert console.state("plan.path")
    assert [e for e in console.errors if not HTTP_ERROR_LOG.match(e)] == []
