"""Request values checked and converted for the models: numbers, seeds, work, scans, goals, radii.

Every check raises InvalidError (a 422) with a message that names the value; nothing here knows
about models beyond the number of rays a model takes.
"""

import functools
import math

import numpy as np
from diffnav_server.engine.errors import InvalidError
from diffnav_server.engine.types import GoalTolerance, Scan

from diffnav.constants import NO_HIT_RANGE
from diffnav.maps import MapFrame, OccupancyMap
from diffnav.se2 import wrap_angle

MAX_ROBOT_RADIUS = 100.0  # meters: a larger robot radius is a 422


def finite(name: str, values) -> np.ndarray:
    try:
        a = np.asarray(values, dtype=np.float64)
    except (TypeError, ValueError):
        raise InvalidError(f"{name} must be numbers, got {values!r}") from None
    if not np.isfinite(a).all():
        raise InvalidError(f"{name} must be finite")
    return a


@functools.lru_cache(maxsize=256)
def nearest_rays(n: int, angle_min: float, increment: float, num_rays: int) -> np.ndarray:
    """The scan ray nearest (on the circle) to each model ray: a robot's scans keep one
    geometry, so replans look it up instead of comparing all n x R angles again.  # (R,)"""
    angles = angle_min + increment * np.arange(n)  # (n,)
    targets = 2.0 * math.pi * np.arange(num_rays) / num_rays  # (R,)
    nearest = np.abs(wrap_angle(targets[:, None] - angles[None, :])).argmin(axis=1)  # (R,)
    nearest.flags.writeable = False  # shared between calls
    return nearest


def rng(seed) -> np.random.Generator:
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int | np.integer) or seed < 0):
        raise InvalidError(f"seed must be a non-negative integer or null, got {seed!r}")
    return np.random.default_rng(seed)


def check_work(num_samples, steps, max_samples: int, max_steps: int) -> None:
    for name, value, most in (
        ("num_samples", num_samples, max_samples),
        ("steps", steps, max_steps),
    ):
        if isinstance(value, bool) or not isinstance(value, int | np.integer) or not 1 <= value <= most:
            raise InvalidError(f"{name} must be an integer in [1, {most}], got {value!r}")


def scan_arrays(scan: Scan) -> tuple[np.ndarray, float, float, float]:
    """A LaserScan checked: its ranges (NaN = null), angle_min, angle_increment and range_max.  # (n,)"""
    if not isinstance(scan, Scan):
        raise InvalidError(f"scan must be a Scan, got {type(scan).__name__}")
    try:
        raw = scan.ranges  # an array already (NaN for null) from the API layers: no per-ray Python loop
        ranges = np.asarray(
            raw if isinstance(raw, np.ndarray) else [math.nan if r is None else r for r in raw],
            dtype=np.float64,
        )
        n = len(ranges)
        increment = 2.0 * math.pi / max(n, 1) if scan.angle_increment is None else float(scan.angle_increment)
        angle_min, range_max = float(scan.angle_min), float(scan.range_max)
    except (TypeError, ValueError) as e:
        raise InvalidError(f"malformed scan: {e}") from None
    if ranges.ndim != 1 or n == 0:
        raise InvalidError(f"scan ranges must be a non-empty list of numbers, got shape {ranges.shape}")
    if np.isinf(ranges).any() or (ranges < 0).any():
        raise InvalidError("scan ranges must be finite and >= 0 (null/NaN for no hit)")
    if not (math.isfinite(angle_min) and math.isfinite(increment) and increment != 0.0):
        raise InvalidError("scan angle_min and angle_increment must be finite, the increment nonzero")
    if math.isnan(range_max) or range_max <= 0.0:
        raise InvalidError("scan range_max must be > 0")
    if n * abs(increment) < 2.0 * math.pi * (1.0 - 1e-6):
        raise InvalidError(
            f"the scan covers {math.degrees(n * abs(increment)):.1f} degrees; this model needs "
            "rays over the full circle"
        )
    return ranges, angle_min, increment, range_max


def model_scan(scan: Scan, frame: MapFrame, num_rays: int) -> np.ndarray:
    """A LaserScan -> the model's `num_rays` normalized ranges (no hit = NO_HIT_RANGE).  # (R,)"""
    ranges, angle_min, increment, range_max = scan_arrays(scan)
    hit = np.isfinite(ranges) & (ranges < range_max)
    # A range past NO_HIT_RANGE ends outside the map, where nothing is hit: the same as no hit
    # (and no huge range overflows the float32 model input).
    with np.errstate(over="ignore"):
        normalized = np.where(
            hit, np.minimum(frame.range_to_norm(np.where(hit, ranges, 0.0)), NO_HIT_RANGE), NO_HIT_RANGE
        )
    return normalized[nearest_rays(len(ranges), angle_min, increment, num_rays)].astype(np.float32)


def goal_pose(goal) -> np.ndarray:
    """A goal Pose (or x, y, theta) in meters, heading wrapped (the models know wrapped headings).  # (3,)"""
    from diffnav_server.engine.types import Pose

    goal_m = finite("goal", Pose.to_array(goal) if isinstance(goal, Pose) else goal)
    if goal_m.shape != (3,):
        raise InvalidError("goal must be a pose (x, y, theta)")
    return np.array([goal_m[0], goal_m[1], wrap_angle(goal_m[2])])


def robot_radius(value) -> float:
    """The robot's radius in meters, checked (0: a point robot)."""
    radius = float(finite("robot_radius", value))
    if not 0.0 <= radius <= MAX_ROBOT_RADIUS:
        raise InvalidError(f"robot_radius must be in [0, {MAX_ROBOT_RADIUS}] meters, got {radius}")
    return radius


def goal_tolerance(tolerance, occ: OccupancyMap) -> GoalTolerance:
    """A session's goal tolerance, checked; True: the default (2% of the map's longer side)."""
    if tolerance is True:
        return GoalTolerance(0.02 * max(occ.grid.shape) * occ.resolution)
    if not isinstance(tolerance, GoalTolerance):
        raise InvalidError(f"goal_tolerance must be a GoalTolerance, got {type(tolerance).__name__}")
    xy = finite("goal_tolerance.xy", tolerance.xy)
    theta = None if tolerance.theta is None else finite("goal_tolerance.theta", tolerance.theta)
    if xy <= 0 or (theta is not None and theta <= 0):
        raise InvalidError("goal_tolerance values must be > 0")
    return GoalTolerance(float(xy), None if theta is None else float(theta))
