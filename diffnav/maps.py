"""Metric occupancy maps (ROS conventions) and their one mapping to the models' frame.

An `OccupancyMap` is a bool grid with row 0 at origin.y (the bottom), as in
`nav_msgs/OccupancyGrid`; both wire forms of the contract (OccupancyGrid and map_server)
become one, with one content id. `MapFrame` pads the map to a square centered on the map's
center and scales it to [-1, 1]^2; `resample_to_raster` max-pools it to the model raster.
"""

import hashlib
import io
import math
import struct
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from diffnav.constants import MAP_SIZE

MAX_CELLS = 4096  # largest accepted width and height (the wire contract's limit)
OBSTACLE_VALUE = 50  # OccupancyGrid values >= this are obstacles


def _check_finite(name: str, value: float) -> float:
    try:
        value = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{name} must be a number, got {value!r}") from None
    if not math.isfinite(value):
        raise ValueError(f"{name} must be finite, got {value}")
    return value + 0.0  # -0.0 -> 0.0, so equal maps hash equally


def _check_size(width: int, height: int) -> None:
    if not (1 <= width <= MAX_CELLS and 1 <= height <= MAX_CELLS):
        raise ValueError(f"map size {width}x{height} cells is outside 1x1 .. {MAX_CELLS}x{MAX_CELLS}")


def _check_resolution(resolution: float) -> float:
    resolution = _check_finite("resolution", resolution)
    if resolution <= 0:
        raise ValueError(f"resolution must be > 0, got {resolution}")
    return resolution


def _check_theta(theta: float) -> None:
    if _check_finite("origin theta", theta) != 0.0:
        raise ValueError(f"origin theta must be 0 (rotated maps are not supported), got {theta}")


@dataclass(frozen=True)
class OccupancyMap:
    """A metric occupancy grid; unknown cells are free."""

    grid: np.ndarray  # (H, W) bool, True = obstacle, row 0 at origin_y
    resolution: float  # meters per cell
    origin_x: float  # map-frame x of the left edge of column 0 (meters)
    origin_y: float  # map-frame y of the bottom edge of row 0 (meters)

    def __post_init__(self):
        grid = np.asarray(self.grid)
        if grid.ndim != 2:
            raise ValueError(f"occupancy grid must be 2D, got shape {grid.shape}")
        _check_size(grid.shape[1], grid.shape[0])
        object.__setattr__(self, "grid", np.ascontiguousarray(grid, dtype=bool))
        object.__setattr__(self, "resolution", _check_resolution(self.resolution))
        object.__setattr__(self, "origin_x", _check_finite("origin x", self.origin_x))
        object.__setattr__(self, "origin_y", _check_finite("origin y", self.origin_y))

    @property
    def height(self) -> int:
        return self.grid.shape[0]

    @property
    def width(self) -> int:
        return self.grid.shape[1]

    def content_id(self) -> str:
        """sha256 over shape, resolution, origin and the packed cells: equal maps, equal ids."""
        header = struct.pack("<qqddd", self.height, self.width, self.resolution, self.origin_x, self.origin_y)
        digest = hashlib.sha256(b"diffnav-map-v1")
        digest.update(header)
        digest.update(np.packbits(self.grid).tobytes())
        return digest.hexdigest()


def from_occupancy_grid(
    width: int,
    height: int,
    resolution: float,
    origin_x: float,
    origin_y: float,
    data,
    origin_theta: float = 0.0,
) -> OccupancyMap:
    """The OccupancyGrid form: row-major `data`, width*height values in -1..100, row 0 at the bottom."""
    if not all(isinstance(n, (int, np.integer)) and not isinstance(n, bool) for n in (width, height)):
        raise ValueError(f"width and height must be integers, got {width!r} and {height!r}")
    _check_size(width, height)
    _check_theta(origin_theta)
    values = np.asarray(data)
    if values.ndim != 1 or values.size != width * height:
        raise ValueError(f"occupancy data must be a flat list of width*height = {width * height} values")
    integral = np.issubdtype(values.dtype, np.integer) or (
        np.issubdtype(values.dtype, np.floating) and np.all(values == np.round(values))
    )
    if not integral:
        raise ValueError("occupancy data values must be integers")
    if values.size and (values.min() < -1 or values.max() > 100):
        raise ValueError("occupancy data values must lie in -1..100")
    grid = (values >= OBSTACLE_VALUE).reshape(height, width)
    return OccupancyMap(grid, resolution, origin_x, origin_y)


def _image_values(image_bytes: bytes) -> np.ndarray:
    """Gray values 0..255 of a PGM/PNG image, as map_server reads them.  # (rows, cols)

    Color images are averaged over their color channels; alpha is ignored.
    """
    from PIL import Image, UnidentifiedImageError

    try:
        image = Image.open(io.BytesIO(image_bytes))
    except (UnidentifiedImageError, OSError, ValueError) as error:
        raise ValueError(f"cannot decode the map image: {error}") from None
    _check_size(*image.size)  # before decoding the pixels
    try:
        if image.mode in ("I", "I;16", "I;16B", "I;16L"):
            return np.asarray(image, dtype=np.float64) * (255.0 / 65535.0)
        if image.mode in ("1", "L", "LA", "P", "PA"):
            image = image.convert("L")
            return np.asarray(image, dtype=np.float64)
        return np.asarray(image.convert("RGB"), dtype=np.float64).mean(axis=-1)
    except (OSError, ValueError) as error:
        raise ValueError(f"cannot decode the map image: {error}") from None


def from_map_server(
    image_bytes: bytes,
    resolution: float,
    origin,
    negate: int = 0,
    occupied_thresh: float = 0.65,
    free_thresh: float = 0.196,
) -> OccupancyMap:
    """The map_server form: the image's top row is the map's largest y.

    Occupancy p = (255 - v) / 255 (v / 255 with negate); a cell is an obstacle when
    p > occupied_thresh. Free and unknown cells are both free space here.
    """
    if negate not in (0, 1, False, True):
        raise ValueError(f"negate must be 0 or 1, got {negate!r}")
    occupied_thresh = _check_finite("occupied_thresh", occupied_thresh)
    free_thresh = _check_finite("free_thresh", free_thresh)
    if not (0.0 <= free_thresh <= occupied_thresh <= 1.0):
        raise ValueError("thresholds must satisfy 0 <= free_thresh <= occupied_thresh <= 1")
    try:
        origin_x, origin_y, origin_theta = origin
    except (TypeError, ValueError):
        raise ValueError(f"origin must be [x, y, theta], got {origin!r}") from None
    _check_theta(origin_theta)
    _check_resolution(resolution)
    values = _image_values(image_bytes)  # (rows, cols), top row first
    p = values / 255.0 if negate else (255.0 - values) / 255.0
    grid = np.flipud(p > occupied_thresh)
    return OccupancyMap(grid, resolution, origin_x, origin_y)


def load_ros_yaml(path: str | Path) -> OccupancyMap:
    """A ROS map YAML (image path relative to the YAML) as map_server would load it."""
    import yaml

    path = Path(path)
    try:
        meta = yaml.safe_load(path.read_text())
    except (OSError, yaml.YAMLError) as error:
        raise ValueError(f"cannot read map YAML {path}: {error}") from None
    if not isinstance(meta, dict) or "image" not in meta or "resolution" not in meta or "origin" not in meta:
        raise ValueError(f"{path}: a map YAML needs image, resolution and origin")
    if meta.get("mode", "trinary") not in ("trinary", "scale"):
        raise ValueError(f"{path}: map mode {meta['mode']!r} is not supported (trinary or scale)")
    image_path = path.parent / str(meta["image"])
    try:
        image_bytes = image_path.read_bytes()
    except OSError as error:
        raise ValueError(f"cannot read map image {image_path}: {error}") from None
    return from_map_server(
        image_bytes,
        meta["resolution"],
        meta["origin"],
        negate=int(meta.get("negate", 0)),
        occupied_thresh=meta.get("occupied_thresh", 0.65),
        free_thresh=meta.get("free_thresh", 0.196),
    )


@dataclass(frozen=True)
class MapFrame:
    """Metric map frame <-> the models' normalized frame [-1, 1]^2 (headings unchanged)."""

    center_x: float  # map-frame x of the map's center (meters)
    center_y: float  # map-frame y of the map's center (meters)
    half_side: float  # half the side of the padded square, S / 2 (meters per normalized unit)

    @classmethod
    def of(cls, occ_map: OccupancyMap) -> "MapFrame":
        """The square of side max(W, H) * resolution centered on the map."""
        res = occ_map.resolution
        return cls(
            center_x=occ_map.origin_x + occ_map.width * res / 2.0,
            center_y=occ_map.origin_y + occ_map.height * res / 2.0,
            half_side=max(occ_map.width, occ_map.height) * res / 2.0,
        )

    def to_norm(self, poses: np.ndarray) -> np.ndarray:
        """Metric points (..., 2) or poses (..., 3) to normalized ones."""
        out = np.array(poses, dtype=np.float64)
        out[..., 0] = (out[..., 0] - self.center_x) / self.half_side
        out[..., 1] = (out[..., 1] - self.center_y) / self.half_side
        return out

    def to_metric(self, poses: np.ndarray) -> np.ndarray:
        """Normalized points (..., 2) or poses (..., 3) to metric ones."""
        out = np.array(poses, dtype=np.float64)
        out[..., 0] = out[..., 0] * self.half_side + self.center_x
        out[..., 1] = out[..., 1] * self.half_side + self.center_y
        return out

    def range_to_norm(self, ranges: np.ndarray) -> np.ndarray:
        """Metric ranges to normalized ones (inf and NaN pass through)."""
        return np.asarray(ranges, dtype=np.float64) / self.half_side

    def range_to_metric(self, ranges: np.ndarray) -> np.ndarray:
        """Normalized ranges to metric ones (inf and NaN pass through)."""
        return np.asarray(ranges, dtype=np.float64) * self.half_side


def _overlap_bounds(cells: int, side: int, size: int) -> tuple[np.ndarray, np.ndarray]:
    """Per model cell, the [lo, hi) range of source cells overlapping it along one axis.

    The `cells` source cells sit centered in a padded line of `side` cells that `size` model
    cells split evenly; integer arithmetic keeps the bounds exact.
    """
    k = np.arange(size + 1, dtype=np.int64)
    num = 2 * k * side - (side - cells) * size  # 2 * size * (source coordinate of model edge k)
    den = 2 * size
    lo = np.clip(num[:-1] // den, 0, cells)
    hi = np.clip(-(-num[1:] // den), 0, cells)
    return lo, hi


def _max_pool(grid: np.ndarray, lo: np.ndarray, hi: np.ndarray, axis: int) -> np.ndarray:
    """Any-obstacle over the source ranges [lo, hi) along `axis` (empty ranges are free)."""
    padded = np.concatenate([grid, np.zeros_like(grid.take([0], axis=axis))], axis=axis)  # room for hi = n
    pooled = np.logical_or.reduceat(padded, np.stack([lo, hi], axis=1).ravel(), axis=axis)
    pooled = pooled.take(np.arange(0, 2 * len(lo), 2), axis=axis)  # the [lo, hi) reductions
    shape = [1, 1]
    shape[axis] = len(lo)
    return pooled & (hi > lo).reshape(shape)


def resample_to_raster(occ_map: OccupancyMap, size: int = MAP_SIZE) -> tuple[np.ndarray, MapFrame]:
    """The model raster (size, size) bool of a map: a cell is occupied when any source cell
    overlapping it is an obstacle (max pooling keeps one-cell walls); padding is free."""
    height, width = occ_map.grid.shape
    side = max(width, height)
    rows = _max_pool(occ_map.grid, *_overlap_bounds(height, side, size), axis=0)  # (size, W)
    raster = _max_pool(rows, *_overlap_bounds(width, side, size), axis=1)  # (size, size)
    return raster, MapFrame.of(occ_map)


def raster_occupied(raster: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Whether normalized points fall in an occupied cell of a bool raster over [-1, 1]^2
    (row 0 at the bottom); points outside the raster are free.  # (H, W), (..., 2) -> (...)"""
    height, width = raster.shape
    col = np.floor((points[..., 0] + 1.0) * (width / 2.0)).astype(np.int64)
    row = np.floor((points[..., 1] + 1.0) * (height / 2.0)).astype(np.int64)
    inside = (col >= 0) & (col < width) & (row >= 0) & (row < height)
    return raster.ravel().take(row * width + col, mode="clip") & inside  # off-raster lookups masked
