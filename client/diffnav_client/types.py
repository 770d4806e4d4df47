"""Typed results and inputs of the diffnav API (metric, map frame, REP 103), and their JSON forms."""

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class Pose:
    x: float
    y: float
    theta: float = 0.0

    def to_dict(self) -> dict:
        return {"x": float(self.x), "y": float(self.y), "theta": float(self.theta)}

    @classmethod
    def from_dict(cls, d: dict) -> "Pose":
        return cls(d["x"], d["y"], d["theta"])


@dataclass(frozen=True)
class WeightedPose(Pose):
    density: float = 0.0

    @classmethod
    def from_dict(cls, d: dict) -> "WeightedPose":
        return cls(d["x"], d["y"], d["theta"], d["density"])


@dataclass(frozen=True)
class Odometry:
    """Motion since the last replan, in the robot's frame at the last call."""

    dx: float
    dy: float
    dtheta: float

    def to_dict(self) -> dict:
        return {"dx": float(self.dx), "dy": float(self.dy), "dtheta": float(self.dtheta)}


@dataclass
class Scan:
    """A LaserScan; any non-finite range (NaN, inf) is sent as null, a ray that hit nothing."""

    ranges: Sequence[float | None]
    angle_min: float = 0.0
    angle_increment: float | None = None  # None: 2*pi / len(ranges)
    range_max: float | None = None  # None: infinity

    def to_dict(self) -> dict:
        ranges = [
            None if r is None or not math.isfinite(r) else float(r) for r in np.asarray(self.ranges, float)
        ]
        body = {"ranges": ranges, "angle_min": float(self.angle_min)}
        if self.angle_increment is not None:
            body["angle_increment"] = float(self.angle_increment)
        if self.range_max is not None:
            body["range_max"] = float(self.range_max)
        return body


def scan_dict(scan) -> dict:
    """A Scan, a dict in the wire form, or a bare sequence of ranges -> the wire form."""
    if isinstance(scan, dict):
        return scan
    return (scan if isinstance(scan, Scan) else Scan(scan)).to_dict()


def pose_dict(pose) -> dict:
    """A Pose, a dict or an (x, y, theta) sequence -> the wire form."""
    if isinstance(pose, Pose):
        return pose.to_dict()
    if isinstance(pose, dict):
        return pose
    x, y, theta = pose
    return Pose(x, y, theta).to_dict()


def _path(poses: list[dict]) -> list[Pose]:
    return [Pose.from_dict(p) for p in poses]


@dataclass(frozen=True)
class MapInfo:
    map_id: str
    width: int
    height: int
    resolution: float
    origin: Pose

    @classmethod
    def from_dict(cls, d: dict) -> "MapInfo":
        return cls(d["map_id"], d["width"], d["height"], d["resolution"], Pose.from_dict(d["origin"]))


@dataclass(frozen=True)
class ModelInfo:
    name: str
    version: str
    kind: str
    map_size: int
    num_rays: int
    horizon: int
    default: bool

    @classmethod
    def from_dict(cls, d: dict) -> "ModelInfo":
        return cls(
            **{k: d[k] for k in ("name", "version", "kind", "map_size", "num_rays", "horizon", "default")}
        )


@dataclass
class LocalizeResult:
    pose: Pose
    samples: list[WeightedPose] | None
    model: str
    timing_ms: dict[str, float] = field(default_factory=dict)

    @classmethod
    def from_dict(cls, d: dict) -> "LocalizeResult":
        samples = None if d.get("samples") is None else [WeightedPose.from_dict(s) for s in d["samples"]]
        return cls(Pose.from_dict(d["pose"]), samples, d["model"], dict(d["timing_ms"]))


@dataclass
class PlanResult:
    path: list[Pose]  # path[0] = start
    start: Pose
    collision_free: bool
    candidates: list[list[Pose]] | None
    model: str
    timing_ms: dict[str, float] = field(default_factory=dict)
    session_id: str | None = None  # set when the plan opened a replanning session

    @classmethod
    def from_dict(cls, d: dict) -> "PlanResult":
        candidates = None if d.get("candidates") is None else [_path(c) for c in d["candidates"]]
        return cls(
            _path(d["path"]),
            Pose.from_dict(d["start"]),
            d["collision_free"],
            candidates,
            d["model"],
            dict(d["timing_ms"]),
            d.get("session_id"),
        )


@dataclass
class ReplanResult:
    path: list[Pose]
    start: Pose
    collision_free: bool
    seq: int
    timing_ms: dict[str, float] = field(default_factory=dict)
    warm_start: bool = True  # False when the server fell back to a full plan

    @classmethod
    def from_dict(cls, d: dict) -> "ReplanResult":
        path, start = _path(d["path"]), Pose.from_dict(d["start"])
        timing, warm = dict(d["timing_ms"]), d.get("warm_start", True)
        return cls(path, start, d["collision_free"], d["seq"], timing, warm)
