"""Build the two wire forms of a map: from ROS map_server files, or from an occupancy array."""

import base64
from pathlib import Path

import numpy as np


def _yaml_fields(text: str) -> dict:
    """The flat `key: value` lines of a map_server YAML (no PyYAML dependency for this one format)."""
    fields = {}
    for line in text.splitlines():
        line = line.split("#", 1)[0].strip()
        if ":" in line:
            key, value = (s.strip() for s in line.split(":", 1))
            fields[key] = value.strip("'\"")
    return fields


def load_ros_map(yaml_path: str | Path) -> dict:
    """A map_server YAML + its PGM/PNG image -> the API's map_server map form."""
    yaml_path = Path(yaml_path)
    fields = _yaml_fields(yaml_path.read_text())
    missing = {"image", "resolution", "origin"} - set(fields)
    if missing:
        raise ValueError(f"{yaml_path}: missing {sorted(missing)}")
    origin = [float(v) for v in fields["origin"].strip("[]").split(",")]
    body = {
        "image_base64": base64.b64encode((yaml_path.parent / fields["image"]).read_bytes()).decode(),
        "resolution": float(fields["resolution"]),
        "origin": origin,
        "negate": int(fields.get("negate", 0)),
    }
    for key in ("occupied_thresh", "free_thresh"):
        if key in fields:
            body[key] = float(fields[key])
    if "mode" in fields:
        body["mode"] = fields["mode"]
    return body


def occupancy_grid(occupied: np.ndarray, resolution: float, origin: tuple[float, float] = (0.0, 0.0)) -> dict:
    """An (H, W) array, row 0 at origin y (bool obstacles, or -1/0..100 values) -> the OccupancyGrid form."""
    occupied = np.asarray(occupied)
    if occupied.ndim != 2:
        raise ValueError(f"occupancy must be 2-D (H, W), got shape {occupied.shape}")
    values = np.where(occupied, 100, 0) if occupied.dtype == bool else occupied.astype(np.int64)
    height, width = occupied.shape
    return {
        "width": width,
        "height": height,
        "resolution": float(resolution),
        "origin": {"x": float(origin[0]), "y": float(origin[1]), "theta": 0.0},
        "data": values.reshape(-1).tolist(),
    }


def cast_scan(
    occupied: np.ndarray,
    resolution: float,
    pose,
    num_rays: int = 64,
    origin: tuple[float, float] = (0.0, 0.0),
    range_max: float | None = None,
) -> list[float | None]:
    """A simulated LaserScan's ranges from `pose` (x, y, theta) on an (H, W) bool grid, row 0 at
    origin y, by the contract's rules: ray k at theta + 2 pi k / num_rays ends at the first obstacle
    cell; a ray that leaves the map (or passes range_max) hit nothing (None). Marched a quarter
    cell at a time: for tests and examples, not a reference raycaster."""
    occupied = np.asarray(occupied, dtype=bool)
    height, width = occupied.shape
    x, y, theta = (float(v) for v in pose)
    angles = theta + 2 * np.pi * np.arange(num_rays) / num_rays  # (R,)
    steps = np.arange(1, 4 * (height + width)) * (resolution / 4)  # (S,) far enough to leave the map
    xy = (
        np.array([x - origin[0], y - origin[1]])
        + steps[None, :, None] * np.stack([np.cos(angles), np.sin(angles)], -1)[:, None]
    )  # (R, S, 2)
    cells = np.floor(xy / resolution).astype(int)
    inside = (cells[..., 0] >= 0) & (cells[..., 0] < width) & (cells[..., 1] >= 0) & (cells[..., 1] < height)
    hit = inside & occupied[cells[..., 1].clip(0, height - 1), cells[..., 0].clip(0, width - 1)]  # (R, S)
    first = np.where(hit.any(1), hit.argmax(1), -1)
    ranges = [float(steps[k]) if k >= 0 else None for k in first]
    return [None if r is None or (range_max is not None and r >= range_max) else r for r in ranges]
