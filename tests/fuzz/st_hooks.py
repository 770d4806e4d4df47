"""schemathesis hooks: the request rules JSON Schema cannot state, applied to the cases schemathesis
means to be valid, so `positive_data_acceptance` tests the server and not the generator.

Each rule is in the served document's descriptions (server/schemas.py): an OccupancyGrid has
width * height values, a map_server image decodes and free_thresh <= occupied_thresh, a scan's
rays cover the full circle, and a replan's scan has its session's rays and its odometry stays
within the session's map. Cases meant to be invalid are sent as generated.
"""

import base64
import hashlib
import io
import math

import numpy as np
import schemathesis
from PIL import Image

MAX_GRID_CELLS = 1 << 16  # larger generated grids are cut down to keep the bodies small


def _valid_grid(grid: dict) -> None:
    width, height = int(grid["width"]), int(grid["height"])  # a JSON integer may come as 3.0
    while width * height > MAX_GRID_CELLS:
        width, height = max(1, width // 2), max(1, height // 2)
    values = grid["data"] or [0]
    grid["width"], grid["height"] = width, height
    grid["data"] = [values[i % len(values)] for i in range(width * height)]


def _valid_image(image_map: dict) -> None:
    """A PNG made from the generated string (its size and pixels), so every case sends another map."""
    digest = hashlib.sha256(image_map["image_base64"].encode("utf-8", "surrogatepass")).digest()
    side = 1 + digest[0] % 48
    pixels = np.random.default_rng(list(digest)).integers(0, 256, (side, 1 + digest[1] % 48))  # (H, W)
    out = io.BytesIO()
    Image.fromarray(pixels.astype(np.uint8), mode="L").save(out, format="PNG")
    image_map["image_base64"] = base64.b64encode(out.getvalue()).decode()
    occupied, free = image_map.get("occupied_thresh", 0.65), image_map.get("free_thresh", 0.196)
    if free > occupied:
        image_map["occupied_thresh"], image_map["free_thresh"] = free, occupied


def _valid_map(body: dict) -> None:
    if "image_base64" in body:
        _valid_image(body)
    elif {"width", "height", "data"} <= body.keys():
        _valid_grid(body)


def _valid_scan(scan: dict) -> None:
    increment = scan.get("angle_increment")
    if increment is not None and len(scan["ranges"]) * abs(increment) < 2 * math.pi * (1 - 1e-6):
        scan["angle_increment"] = None  # the default: rays spread over the full circle


SESSION_RAYS: dict[str, int] = {}  # session id -> rays of its scans (a replan's scan must match)


def _valid_replan(body: dict, session_id) -> None:
    """A replan's scan has its session's ray count, and no translation: a move past the session map's
    diagonal is a 422, and the map is the session's."""
    rays = SESSION_RAYS.get(session_id)
    ranges = body.get("scan", {}).get("ranges")
    if rays is not None and isinstance(ranges, list) and ranges:
        body["scan"]["ranges"] = [ranges[i % len(ranges)] for i in range(rays)]
    if isinstance(body.get("odometry"), dict):
        body["odometry"]["dx"] = body["odometry"]["dy"] = 0.0


@schemathesis.hook
def before_call(context, case, kwargs):
    """Runs on the final case (the stateful phase fills in linked ids after generation)."""
    meta = case.meta
    if meta is None or not meta.generation.mode.is_positive or not isinstance(case.body, dict):
        return
    body = case.body
    if case.operation.path == "/v1/maps":
        _valid_map(body)
    if isinstance(body.get("map"), dict):
        _valid_map(body["map"])
    if isinstance(body.get("scan"), dict) and isinstance(body["scan"].get("ranges"), list):
        _valid_scan(body["scan"])
    if case.operation.path.endswith("/replan"):
        _valid_replan(body, case.path_parameters.get("session_id"))


@schemathesis.hook
def after_call(context, case, response):
    if case.operation.path == "/v1/sessions" and response.status_code == 201:
        SESSION_RAYS[response.json()["session_id"]] = len(case.body["scan"]["ranges"])
