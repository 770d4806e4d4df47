"""Pydantic models of the wire contract (shared/spec/API.md): the REST bodies, also used to
validate the gRPC messages, so both transports accept and refuse exactly the same requests.

They check types, finiteness (NaN/inf anywhere is a 422) and simple ranges; checks that
depend on the server's limits or on the map's content live in `diffnav_server.service`.
"""

from typing import Annotated, Literal

from diffnav_server.engine.limits import EngineLimits
from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    FiniteFloat,
    StrictBool,
    Tag,
    model_validator,
)

from diffnav.maps import MAX_CELLS


def _number(value):
    """A JSON number only: pydantic's lax mode would also read true/false and numeric strings."""
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"expected a number, got {type(value).__name__}")
    return value


Number = BeforeValidator(_number)  # last in an Annotated, so the JSON schema keeps the bounds before it
Integer = Annotated[int, Number]
# RFC 8259's interoperable integers: a larger seed is not exact in every JSON parser (nor in the
# OpenAPI document, whose bounds are floats).
MAX_SEED = 2**53 - 1
Seed = Annotated[int, Field(ge=0, le=MAX_SEED), Number]
Count = Annotated[int, Field(ge=1), Number]
# Magnitudes beyond these are out of range (422): far past any real map, and they keep every value
# the engine derives from a request (map frame, normalized poses, float32 model inputs) finite.
MAX_COORD = 1e9  # meters: positions, map origins, odometry
MAX_ANGLE = 1e6  # radians: headings and scan angles (wrapped by the server)
Coord = Annotated[FiniteFloat, Field(ge=-MAX_COORD, le=MAX_COORD), Number]
Angle = Annotated[FiniteFloat, Field(ge=-MAX_ANGLE, le=MAX_ANGLE), Number]
COORD_SCHEMA = {"type": "number", "minimum": -MAX_COORD, "maximum": MAX_COORD}  # Coord's, for prefixItems
Resolution = Annotated[FiniteFloat, Field(ge=1e-6, le=1e6), Number]  # meters per cell
# v1.1: milliseconds to answer within, with fewer steps or samples if need be (diffnav_server.admission)
Deadline = Annotated[FiniteFloat, Field(gt=0, le=600_000), Number]
RayRange = Annotated[FiniteFloat, Field(ge=0), Number]  # meters to the hit (null: no hit)
DEFAULT_LIMITS = EngineLimits()  # what `diffnav serve` enforces unless its flags say otherwise


def stated(**bounds):
    """Bounds the OpenAPI document states but the server checks itself: against its configured
    limits (--max-samples, --max-steps; the document gives the defaults) or with its own status
    (a map over MAX_CELLS a side is a 413, not a 422)."""
    return Field(json_schema_extra=bounds)


Occupancy = Annotated[int, Number, stated(minimum=-1, maximum=100)]  # a cell: -1 unknown, 0..100 (else 422)


class Pose(BaseModel):
    x: Coord
    y: Coord
    theta: Angle = 0.0


class OccupancyGridMap(BaseModel):
    """nav_msgs/OccupancyGrid form: row-major data, row 0 at origin.y, -1 unknown, 0..100."""

    # The grid form is any map without image_base64: how the server tells the two forms apart.
    model_config = ConfigDict(json_schema_extra={"not": {"required": ["image_base64"]}})

    width: Annotated[Count, stated(maximum=MAX_CELLS)]
    height: Annotated[Count, stated(maximum=MAX_CELLS)]
    resolution: Resolution
    origin: Annotated[
        Pose,
        Field(description="theta must be 0 (rotated maps are a 422)"),
        stated(properties={"theta": {"const": 0}}),
    ]
    data: Annotated[
        list[Occupancy],
        Field(description="exactly width * height values, row-major (row 0 at origin.y)"),
        stated(maxItems=MAX_CELLS**2),
    ]


class MapServerMap(BaseModel):
    """ROS map_server form: a map YAML's fields plus the image bytes (top row = largest y)."""

    image_base64: Annotated[
        str,
        Field(
            min_length=1,
            description="The map image, base64 (line breaks allowed): a PGM (P2/P5) or PNG whose bytes "
            f"decode (else a 422), at most {MAX_CELLS} pixels a side (else a 413).",
        ),
        stated(format="byte", contentEncoding="base64"),
    ]
    resolution: Resolution
    origin: Annotated[
        list[Coord],
        Field(min_length=3, max_length=3, description="[x, y, yaw]; yaw must be 0 (else a 422)"),
        stated(prefixItems=[COORD_SCHEMA, COORD_SCHEMA, {"const": 0}]),
    ]
    negate: Annotated[Literal[0, 1], Number] = 0  # not true/false: JSON Schema's enum [0, 1] has no booleans
    occupied_thresh: Annotated[FiniteFloat, Field(ge=0, le=1), Number] = 0.65
    free_thresh: Annotated[
        FiniteFloat, Field(ge=0, le=1, description="at most occupied_thresh (else a 422)"), Number
    ] = 0.196
    mode: Literal["trinary", "scale"] = "trinary"  # both: obstacle where occupancy > occupied_thresh


def _map_form(value) -> str:
    """Tell the two map forms apart by their one required field that the other lacks."""
    if isinstance(value, dict):
        return "map_server" if "image_base64" in value else "grid"
    return "map_server" if isinstance(value, MapServerMap) else "grid"


MapBody = Annotated[
    Annotated[OccupancyGridMap, Tag("grid")] | Annotated[MapServerMap, Tag("map_server")],
    Discriminator(_map_form),
]


class Scan(BaseModel):
    """sensor_msgs/LaserScan: ray k at theta + angle_min + k * angle_increment; null = no hit."""

    ranges: Annotated[list[RayRange | None], Field(min_length=1)]
    angle_min: Angle = 0.0
    angle_increment: Annotated[
        Angle | None,
        Field(
            description="Nonzero; default 2 pi / len(ranges). The rays must cover the full circle, "
            "len(ranges) * |angle_increment| >= 2 pi, unless the model takes partial scans (else a 422)."
        ),
    ] = None
    range_max: Annotated[FiniteFloat, Field(gt=0), Number] | None = None


class Odometry(BaseModel):
    dx: Coord
    dy: Coord
    dtheta: Angle


class MapRequest(BaseModel):
    """The fields localize and plan share: a stored (`map_id`) or inline (`map`) map and a scan."""

    model_config = ConfigDict(
        protected_namespaces=(),
        json_schema_extra={  # exactly one of map_id and map (else a 422)
            "oneOf": [
                {"required": ["map_id"], "properties": {"map_id": {"type": "string"}}},
                {"required": ["map"], "properties": {"map": {"type": "object"}}},
            ]
        },
    )

    map_id: Annotated[str | None, Field(description="a stored map (POST /v1/maps); unknown: a 404")] = None
    map: MapBody | None = None
    scan: Scan
    num_samples: Annotated[Count, stated(maximum=DEFAULT_LIMITS.max_samples)] = 64
    seed: Seed | None = None
    model: str | None = None
    deadline_ms: Deadline | None = None
    # v1.1: "posterior" (the default: KDE density times scan likelihood, refined), "kde" (the
    # paper's kernel density rule) or "scan" (the sample the scan fits best); null: the default.
    selection: Annotated[
        Literal["posterior", "kde", "scan"] | None,
        Field(description="the selection rule; null or absent: the server's default, `posterior`"),
    ] = None

    @model_validator(mode="after")
    def _one_map(self):
        if (self.map_id is None) == (self.map is None):
            raise ValueError("give exactly one of map_id and map")
        return self


class LocalizeRequest(MapRequest):
    steps: Annotated[Count, stated(maximum=DEFAULT_LIMITS.max_steps)] = 10
    return_samples: StrictBool = False


class PlanRequest(MapRequest):
    goal: Annotated[
        Pose, Field(description="at most the map's longer side from the map's center, per axis (else a 422)")
    ]
    steps: Annotated[Count, stated(maximum=DEFAULT_LIMITS.max_steps)] = 5
    return_candidates: StrictBool = False  # true/false only: lax bool would take 0, 1, "yes"
    return_mode_paths: Annotated[
        StrictBool, Field(description="v1.1: one path per mode of the start in `mode_paths`")
    ] = False
    robot_radius: Annotated[
        FiniteFloat,
        Field(ge=0, le=100, description="v1.1: meters the path keeps clear of every obstacle cell"),
        Number,
    ] = 0.0


class GoalTolerance(BaseModel):
    """v1.1: a session has arrived within xy meters of the goal (and theta radians, if given)."""

    xy: Annotated[FiniteFloat, Field(gt=0, le=MAX_COORD), Number]
    theta: Annotated[FiniteFloat, Field(gt=0, le=MAX_ANGLE), Number] | None = None


class SessionRequest(PlanRequest):
    goal_tolerance: Annotated[
        GoalTolerance | None, Field(description="default: xy = 2% of the map's longer side, any heading")
    ] = None


class ReplanRequest(BaseModel):
    scan: Annotated[Scan, Field(description="as many rays as the scan that opened the session (else a 422)")]
    odometry: Annotated[
        Odometry | None,
        Field(
            description="Motion since the last call, in the robot's frame at that call; a move farther than "
            "the session map's diagonal is a 422."
        ),
    ] = None


class PoseOut(BaseModel):
    """A pose in a response: any finite value (requests are bounded, answers need not be)."""

    x: FiniteFloat
    y: FiniteFloat
    theta: FiniteFloat


class MapInfo(BaseModel):
    map_id: str
    width: int
    height: int
    resolution: float
    origin: PoseOut


class WeightedPose(PoseOut):
    density: float


class Spread(BaseModel):
    x: float
    y: float
    theta: float


class Mode(PoseOut):
    """v1.1: a pose hypothesis, its posterior weight and its standard deviation per axis."""

    weight: float
    spread: Spread


class Degraded(BaseModel):
    """v1.1: the work a deadline left room for, in an answer that did less than asked."""

    steps: int
    num_samples: int


Absent = Field(default=None, exclude_if=lambda v: v is None)  # left out of the answer when None


class LocalizeResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    pose: PoseOut
    samples: list[WeightedPose] | None
    model: str
    timing_ms: dict[str, float]
    modes: list[Mode]  # v1.1: at most 8, heaviest first, weights summing to 1; pose lies in modes[0]
    confidence: float  # v1.1: modes[0].weight
    degraded: Degraded | None = Absent


class PlanResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    path: list[PoseOut]
    start: PoseOut
    collision_free: bool
    candidates: list[list[PoseOut]] | None
    model: str
    timing_ms: dict[str, float]
    modes: list[Mode]  # v1.1: modes of the start pose
    confidence: float  # v1.1
    mode_paths: list[list[PoseOut]] | None = None  # v1.1: with return_mode_paths, mode_paths[i] from modes[i]
    degraded: Degraded | None = Absent


class SessionResponse(PlanResponse):
    session_id: str
    distance_to_goal: float  # v1.1: meters along the path
    arrived: bool  # v1.1: the estimated pose is within the goal tolerance


class ReplanResponse(BaseModel):
    path: list[PoseOut]
    start: PoseOut
    collision_free: bool
    seq: int
    timing_ms: dict[str, float]
    warm_start: bool  # False when the replan fell back to a full plan
    modes: list[Mode]  # v1.1: modes of the start pose
    confidence: float  # v1.1: the confidence in the start pose
    distance_to_goal: float  # v1.1: meters along the path
    arrived: bool  # v1.1: the estimated pose is within the goal tolerance
    relocalized: bool  # v1.1: the session had lost the robot and relocalized it in this answer


class ModelInfo(BaseModel):
    name: str
    version: str
    kind: str
    map_size: int
    num_rays: int
    horizon: int
    default: bool


class ModelList(BaseModel):
    models: list[ModelInfo]


class Replica(BaseModel):
    """v1.1: one serving process: where maps and sessions live."""

    id: str
    pid: int
    node: str
    maps_cached: int
    sessions: int


class ClusterInfo(BaseModel):
    replicas: list[Replica]


class ErrorDetail(BaseModel):
    code: str
    message: str


class ErrorBody(BaseModel):
    error: ErrorDetail
