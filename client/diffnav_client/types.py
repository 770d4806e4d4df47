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
class Mode:
    """A pose hypothesis: its pose, posterior weight and standard deviation per axis (m, m, rad)."""

    pose: Pose
    weight: float
    spread: Pose

    @classmethod
    def from_dict(cls, d: dict) -> "Mode":
        return cls(Pose.from_dict(d), d["weight"], Pose.from_dict(d["spread"]))


def _modes(d: dict) -> list[Mode]:
    return [Mode.from_dict(m) for m in d.get("modes") or ()]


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
    degraded: dict | None = None  # {"steps", "num_samples"} run to meet deadline_ms; None: as asked
    modes: list[Mode] = field(default_factory=list)  # heaviest first; pose lies in modes[0]
    confidence: float = 1.0  # modes[0].weight

    @classmethod
    def from_dict(cls, d: dict) -> "LocalizeResult":
        samples = None if d.get("samples") is None else [WeightedPose.from_dict(s) for s in d["samples"]]
        return cls(
            Pose.from_dict(d["pose"]),
            samples,
            d["model"],
            dict(d["timing_ms"]),
            d.get("degraded"),
            _modes(d),
            d.get("confidence", 1.0),
        )


@dataclass
class PlanResult:
    path: list[Pose]  # path[0] = start
    start: Pose
    collision_free: bool
    candidates: list[list[Pose]] | None
    model: str
    timing_ms: dict[str, float] = field(default_factory=dict)
    session_id: str | None = None  # set when the plan opened a replanning session
    degraded: dict | None = None  # {"steps", "num_samples"} run to meet deadline_ms; None: as asked
    modes: list[Mode] = field(default_factory=list)  # of the start pose, heaviest first
    confidence: float = 1.0  # modes[0].weight
    mode_paths: list[list[Pose]] | None = None  # with return_mode_paths: mode_paths[i] from modes[i]
    distance_to_goal: float | None = None  # sessions: meters along the path
    arrived: bool | None = None  # sessions: within the goal tolerance

    @classmethod
    def from_dict(cls, d: dict) -> "PlanResult":
        candidates = None if d.get("candidates") is None else [_path(c) for c in d["candidates"]]
        mode_paths = None if d.get("mode_paths") is None else [_path(c) for c in d["mode_paths"]]
        return cls(
            _path(d["path"]),
            Pose.from_dict(d["start"]),
            d["collision_free"],
            candidates,
            d["model"],
            dict(d["timing_ms"]),
            d.get("session_id"),
            d.get("degraded"),
            _modes(d),
            d.get("confidence", 1.0),
            mode_paths,
            d.get("distance_to_goal"),
            d.get("arrived"),
        )


@dataclass
class ReplanResult:
    path: list[Pose]
    start: Pose
    collision_free: bool
    seq: int
    timing_ms: dict[str, float] = field(default_factory=dict)
    warm_start: bool = True  # False when the server fell back to a full plan
    modes: list[Mode] = field(default_factory=list)  # of the start pose
    confidence: float = 1.0  # in the start pose
    distance_to_goal: float = 0.0  # meters along the path
    arrived: bool = False  # within the session's goal tolerance
    relocalized: bool = False  # the session had lost the robot and found it again

    @classmethod
    def from_dict(cls, d: dict) -> "ReplanResult":
        return cls(
            _path(d["path"]),
            Pose.from_dict(d["start"]),
            d["collision_free"],
            d["seq"],
            dict(d["timing_ms"]),
            d.get("warm_start", True),
            _modes(d),
            d.get("confidence", 1.0),
            d.get("distance_to_goal", 0.0),
            bool(d.get("arrived")),
            bool(d.get("relocalized")),
        )
