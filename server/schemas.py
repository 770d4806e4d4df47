"""Pydantic models of the wire contract (shared/spec/API.md): the REST bodies, also used to
validate the gRPC messages, so both transports accept and refuse exactly the same requests.

They check types, finiteness (NaN/inf anywhere is a 422) and simple ranges; checks that
depend on the server's limits or on the map's content live in `diffnav_server.service`.
"""

from typing import Annotated, Literal

from pydantic import (
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    FiniteFloat,
    Tag,
    model_validator,
)


def _number(value):
    """A JSON number only: pydantic's lax mode would also read true/false and numeric strings."""
    if isinstance(value, bool | str | bytes):
        raise ValueError(f"expected a number, got {type(value).__name__}")
    return value


Number = BeforeValidator(_number)  # last in an Annotated, so the JSON schema keeps the bounds before it
Real = Annotated[FiniteFloat, Number]
Integer = Annotated[int, Number]
Seed = Annotated[int, Field(ge=0, lt=2**63), Number]
Count = Annotated[int, Field(ge=1), Number]
# Magnitudes beyond these are out of range (422): far past any real map, and they keep every value
# the engine derives from a request (map frame, normalized poses, float32 model inputs) finite.
MAX_COORD = 1e9  # meters: positions, map origins, odometry
MAX_ANGLE = 1e6  # radians: headings and scan angles (wrapped by the server)
Coord = Annotated[FiniteFloat, Field(ge=-MAX_COORD, le=MAX_COORD), Number]
Angle = Annotated[FiniteFloat, Field(ge=-MAX_ANGLE, le=MAX_ANGLE), Number]
Resolution = Annotated[FiniteFloat, Field(ge=1e-6, le=1e6), Number]  # meters per cell


class Pose(BaseModel):
    x: Coord
    y: Coord
    theta: Angle = 0.0


class OccupancyGridMap(BaseModel):
    """nav_msgs/OccupancyGrid form: row-major data, row 0 at origin.y, -1 unknown, 0..100."""

    width: Count
    height: Count
    resolution: Resolution
    origin: Pose
    data: list[Integer]


class MapServerMap(BaseModel):
    """ROS map_server form: a map YAML's fields plus the image bytes (top row = largest y)."""

    image_base64: str
    resolution: Resolution
    origin: Annotated[list[Coord], Field(min_length=3, max_length=3)]
    negate: Literal[0, 1] = 0
    occupied_thresh: Annotated[FiniteFloat, Field(ge=0, le=1), Number] = 0.65
    free_thresh: Annotated[FiniteFloat, Field(ge=0, le=1), Number] = 0.196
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

    ranges: Annotated[list[Real | None], Field(min_length=1)]
    angle_min: Angle = 0.0
    angle_increment: Angle | None = None
    range_max: Annotated[FiniteFloat, Field(gt=0), Number] | None = None


class Odometry(BaseModel):
    dx: Coord
    dy: Coord
    dtheta: Angle


class MapRequest(BaseModel):
    """The fields localize and plan share: a stored (`map_id`) or inline (`map`) map and a scan."""

    model_config = ConfigDict(protected_namespaces=())

    map_id: str | None = None
    map: MapBody | None = None
    scan: Scan
    num_samples: Count = 64
    seed: Seed | None = None
    model: str | None = None
    # Extension of the contract: "kde" (default, the contract's kernel density selection) or
    # "scan" (the sample whose start pose the scan fits best under the measurement model).
    selection: Literal["kde", "scan"] = "kde"

    @model_validator(mode="after")
    def _one_map(self):
        if (self.map_id is None) == (self.map is None):
            raise ValueError("give exactly one of map_id and map")
        return self


class LocalizeRequest(MapRequest):
    steps: Count = 10
    return_samples: bool = False


class PlanRequest(MapRequest):
    goal: Pose
    steps: Count = 5
    return_candidates: bool = False


class ReplanRequest(BaseModel):
    scan: Scan
    odometry: Odometry | None = None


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


class LocalizeResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    pose: PoseOut
    samples: list[WeightedPose] | None
    model: str
    timing_ms: dict[str, float]


class PlanResponse(BaseModel):
    model_config = ConfigDict(protected_namespaces=())

    path: list[PoseOut]
    start: PoseOut
    collision_free: bool
    candidates: list[list[PoseOut]] | None
    model: str
    timing_ms: dict[str, float]


class SessionResponse(PlanResponse):
    session_id: str


class ReplanResponse(BaseModel):
    path: list[PoseOut]
    start: PoseOut
    collision_free: bool
    seq: int
    timing_ms: dict[str, float]
    warm_start: bool  # False when the replan fell back to a full plan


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


class ErrorDetail(BaseModel):
    code: str
    message: str


class ErrorBody(BaseModel):
    error: ErrorDetail
