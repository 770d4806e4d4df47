"""The engine's value types: metric poses, scans and results, as the API layers see them."""

import math
from dataclasses import dataclass, field

import numpy as np


@dataclass(slots=True)
class Pose:
    """A pose in the map frame: meters and radians (theta wrapped to (-pi, pi] on output).

    A value: nothing changes one after it is made. Not frozen, because a frozen dataclass's
    __init__ costs 4x more, and every replan builds a path of them (32 per robot, ~30 us).
    """

    x: float
    y: float
    theta: float = 0.0

    def to_array(self) -> np.ndarray:
        return np.array([self.x, self.y, self.theta], dtype=np.float64)  # (3,)

    @classmethod
    def from_array(cls, a) -> "Pose":
        return cls(float(a[0]), float(a[1]), float(a[2]))


@dataclass(slots=True)
class Mode:
    """One pose hypothesis: a cluster of samples, its posterior weight and spread per axis."""

    pose: Pose
    weight: float  # the modes of an answer sum to 1
    spread: Pose  # standard deviation per axis: meters, meters, radians


@dataclass(frozen=True)
class GoalTolerance:
    """When a session has arrived: within xy meters of the goal, and theta radians (None: any heading)."""

    xy: float
    theta: float | None = None


@dataclass(frozen=True)
class PlanOptions:
    """What a plan (or a session's opening plan) may ask for besides the map, the scan and the goal."""

    num_samples: int = 64  # samples drawn from the model
    steps: int = 5  # denoising steps
    seed: int | None = None  # fixed: the same answer on every call
    model: str | None = None  # "name" or "name@version"; None: the default joint model
    return_candidates: bool = False  # every sample's path in the answer
    selection: str | None = None  # "posterior" | "kde" | "scan"; None: the server's default
    return_mode_paths: bool = False  # one path per mode of the start
    robot_radius: float = 0.0  # meters the path keeps clear of every obstacle cell


@dataclass(frozen=True)
class Odometry:
    """Motion since the last replan, in the robot's frame at the last call."""

    dx: float
    dy: float
    dtheta: float

    def to_array(self) -> np.ndarray:
        return np.array([self.dx, self.dy, self.dtheta], dtype=np.float64)  # (3,)


@dataclass
class Scan:
    """A LaserScan: ray k at heading + angle_min + k * angle_increment; NaN (null) = no hit."""

    ranges: np.ndarray  # (R,) meters; NaN or >= range_max means the ray hit nothing
    angle_min: float = 0.0
    angle_increment: float | None = None  # None: 2*pi / R (full circle)
    range_max: float = math.inf


@dataclass(frozen=True)
class ModelInfo:
    name: str
    version: str
    kind: str  # "localizer" | "joint"
    map_size: int
    num_rays: int
    horizon: int
    default: bool

    @property
    def ref(self) -> str:
        return f"{self.name}@{self.version}"


@dataclass(frozen=True)
class MapInfo:
    map_id: str
    width: int
    height: int
    resolution: float
    origin: Pose


@dataclass
class LocalizeResult:
    pose: Pose
    samples: list[tuple[Pose, float]] | None  # (pose, KDE density) per sample when asked for
    model: str  # "name@version"
    timing_ms: dict[str, float] = field(default_factory=dict)
    modes: list[Mode] = field(default_factory=list)  # heaviest first; pose lies in modes[0]
    confidence: float = 1.0  # modes[0].weight


@dataclass
class PlanResult:
    path: list[Pose]  # path[0] = start
    start: Pose
    collision_free: bool  # against the posted map's own cells, at full resolution
    candidates: list[list[Pose]] | None
    model: str
    timing_ms: dict[str, float] = field(default_factory=dict)
    modes: list[Mode] = field(default_factory=list)  # of the start pose, heaviest first
    confidence: float = 1.0  # modes[0].weight
    mode_paths: list[list[Pose]] | None = None  # one path per mode when asked for (mode_paths[0] = path)
    distance_to_goal: float | None = None  # sessions only: meters along the path
    arrived: bool | None = None  # sessions only: the estimate is within the goal tolerance


@dataclass
class ReplanResult:
    path: list[Pose]
    start: Pose
    collision_free: bool
    seq: int  # 0 for the session's opening plan, +1 per replan
    timing_ms: dict[str, float] = field(default_factory=dict)
    warm_start: bool = True  # False when the replan fell back to a full plan
    modes: list[Mode] = field(default_factory=list)  # of the start pose
    confidence: float = 1.0  # in the start pose
    distance_to_goal: float = 0.0  # meters along the path
    arrived: bool = False  # the estimated pose is within the session's goal tolerance
    relocalized: bool = False  # the session lost the robot and found it again in this answer
