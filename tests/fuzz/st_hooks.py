"""schemathesis hooks: the request rules JSON Schema cannot state, so `positive_data_acceptance`
tests the server and not the generator.

Each rule is in the served document's descriptions (server/schemas.py): an OccupancyGrid has
width * height values, a map_server image decodes and free_thresh <= occupied_thresh, a scan's
rays cover the full circle, a plan's goal lies at most the map's side from its center, and a
replan's scan has its session's rays and its odometry stays within the session's map. The hook
mends every case, as sent (the stateful phase fills in linked ids after generation), and touches
no value the schema judges: schemathesis re-judges each edited
case, so one meant to be invalid stays invalid unless the edit dropped its only fault, and is then
held to the valid cases' standard.
"""

import base64
import hashlib
import io
import math

import numpy as np
import schemathesis
from PIL import Image

MAX_GRID_CELLS = 1 << 16  # larger generated grids are cut down to keep the bodies small
SESSION_RAYS: dict[str, int] = {}  # session id -> rays of its scans (a replan's scan must match)
MAP_INFO: dict[str, dict] = {}  # map id -> its MapInfo, for the goals of plans on stored maps


def _number(value) -> bool:
    return isinstance(value, int | float) and not isinstance(value, bool)


def _valid_grid(grid: dict) -> None:
    width, height, data = grid.get("width"), grid.get("height"), grid.get("data")
    if not (_number(width) and _number(height) and width >= 1 and height >= 1 and isinstance(data, list)):
        return
    width, height = int(width), int(height)  # a JSON integer may come as 3.0
    while width * height > MAX_GRID_CELLS:
        width, height = max(1, width // 2), max(1, height // 2)
    values = data or [0]
    grid["width"], grid["height"] = width, height
    grid["data"] = [values[i % len(values)] for i in range(width * height)]


def _valid_image(image_map: dict) -> None:
    """A PNG made from the generated string (its size and pixels), so every case sends another map."""
    if not isinstance(image_map["image_base64"], str):
        return
    digest = hashlib.sha256(image_map["image_base64"].encode("utf-8", "surrogatepass")).digest()
    pixels = np.random.default_rng(list(digest)).integers(0, 256, (1 + digest[0] % 48, 1 + digest[1] % 48))
    out = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8), mode="L").save(out, format="PNG")  # (H, W) gray
    image_map["image_base64"] = base64.b64encode(out.getvalue()).decode()
    occupied, free = image_map.get("occupied_thresh", 0.65), image_map.get("free_thresh", 0.196)
    if _number(occupied) and _number(free) and free > occupied:
        image_map["occupied_thresh"], image_map["free_thresh"] = free, occupied


def _valid_map(body) -> None:
    if isinstance(body, dict):
        (_valid_image if "image_base64" in body else _valid_grid)(body)


def _valid_scan(scan) -> None:
    if not isinstance(scan, dict) or not isinstance(scan.get("ranges"), list):
        return
    increment = scan.get("angle_increment")
    if _number(increment) and len(scan["ranges"]) * abs(increment) < 2 * math.pi * (1 - 1e-6):
        scan["angle_increment"] = None  # the default: rays spread over the full circle


def _map_square(body: dict):
    """The center (x, y) and side of the square the server plans in: the map's longer side, centered
    on it (diffnav.maps.MapFrame); None when the case's map is unknown here."""
    map_id = body.get("map_id")
    grid, info = body.get("map"), MAP_INFO.get(map_id) if isinstance(map_id, str) else None
    if isinstance(grid, dict) and "image_base64" in grid:
        try:
            size = Image.open(io.BytesIO(base64.b64decode(grid["image_base64"]))).size  # (W, H)
            x0, y0, res = float(grid["origin"][0]), float(grid["origin"][1]), float(grid["resolution"])
        except Exception:  # a case the schema refuses anyway
            return None
        width, height = size
    elif isinstance(grid, dict) or info is not None:
        source = grid if isinstance(grid, dict) else info
        try:
            origin, res = source["origin"], float(source["resolution"])
            x0, y0, width, height = float(origin["x"]), float(origin["y"]), source["width"], source["height"]
        except (KeyError, TypeError, ValueError):
            return None
    else:
        return None
    if not all(_number(v) for v in (x0, y0, width, height, res)):  # generated values of any type
        return None
    return (x0 + width * res / 2, y0 + height * res / 2), max(width, height) * res


def _valid_goal(body: dict) -> None:
    """A goal farther from the map's center than its side (a 422) is moved onto the center."""
    goal, square = body.get("goal"), _map_square(body)
    if not isinstance(goal, dict) or square is None:
        return
    (cx, cy), side = square
    for axis, center in (("x", cx), ("y", cy)):
        if _number(goal.get(axis)) and abs(goal[axis] - center) > side:
            goal[axis] = center


def _valid_replan(body: dict, session_id) -> None:
    """A replan's scan has its session's ray count, and no translation: a move past the session map's
    diagonal is a 422, and the map is the session's."""
    scan, rays = body.get("scan"), SESSION_RAYS.get(session_id)
    ranges = scan.get("ranges") if isinstance(scan, dict) else None
    if rays is not None and isinstance(ranges, list) and ranges:
        scan["ranges"] = [ranges[i % len(ranges)] for i in range(rays)]
    odometry = body.get("odometry")
    if isinstance(odometry, dict):
        for axis in ("dx", "dy"):
            if _number(odometry.get(axis)):
                odometry[axis] = 0.0


@schemathesis.hook
def before_call(context, case, kwargs):
    body = case.body
    if not isinstance(body, dict):
        return
    path = case.operation.path
    if path == "/v1/maps":
        _valid_map(body)
    _valid_map(body.get("map"))
    if path.endswith("/replan"):
        _valid_replan(body, case.path_parameters.get("session_id"))
    if path in ("/v1/plan", "/v1/sessions"):
        _valid_goal(body)
    _valid_scan(body.get("scan"))


@schemathesis.hook
def after_call(context, case, response):
    if case.operation.path == "/v1/sessions" and response.status_code == 201:
        SESSION_RAYS[response.json()["session_id"]] = len(case.body["scan"]["ranges"])
    if case.operation.path == "/v1/maps" and response.status_code == 201:
        info = response.json()
        MAP_INFO[info["map_id"]] = info
