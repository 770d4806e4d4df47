from google.protobuf.internal import containers as _containers
from google.protobuf import descriptor as _descriptor
from google.protobuf import message as _message
from collections.abc import Iterable as _Iterable, Mapping as _Mapping
from typing import ClassVar as _ClassVar, Optional as _Optional, Union as _Union

DESCRIPTOR: _descriptor.FileDescriptor

class Empty(_message.Message):
    __slots__ = ()
    def __init__(self) -> None: ...

class Pose(_message.Message):
    __slots__ = ("x", "y", "theta")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ...) -> None: ...

class OccupancyGrid(_message.Message):
    __slots__ = ("width", "height", "resolution", "origin", "data")
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    DATA_FIELD_NUMBER: _ClassVar[int]
    width: int
    height: int
    resolution: float
    origin: Pose
    data: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, width: _Optional[int] = ..., height: _Optional[int] = ..., resolution: _Optional[float] = ..., origin: _Optional[_Union[Pose, _Mapping]] = ..., data: _Optional[_Iterable[int]] = ...) -> None: ...

class MapServerMap(_message.Message):
    __slots__ = ("image", "resolution", "origin", "negate", "occupied_thresh", "free_thresh")
    IMAGE_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    NEGATE_FIELD_NUMBER: _ClassVar[int]
    OCCUPIED_THRESH_FIELD_NUMBER: _ClassVar[int]
    FREE_THRESH_FIELD_NUMBER: _ClassVar[int]
    image: bytes
    resolution: float
    origin: _containers.RepeatedScalarFieldContainer[float]
    negate: int
    occupied_thresh: float
    free_thresh: float
    def __init__(self, image: _Optional[bytes] = ..., resolution: _Optional[float] = ..., origin: _Optional[_Iterable[float]] = ..., negate: _Optional[int] = ..., occupied_thresh: _Optional[float] = ..., free_thresh: _Optional[float] = ...) -> None: ...

class Map(_message.Message):
    __slots__ = ("grid", "map_server")
    GRID_FIELD_NUMBER: _ClassVar[int]
    MAP_SERVER_FIELD_NUMBER: _ClassVar[int]
    grid: OccupancyGrid
    map_server: MapServerMap
    def __init__(self, grid: _Optional[_Union[OccupancyGrid, _Mapping]] = ..., map_server: _Optional[_Union[MapServerMap, _Mapping]] = ...) -> None: ...

class MapId(_message.Message):
    __slots__ = ("map_id",)
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    def __init__(self, map_id: _Optional[str] = ...) -> None: ...

class MapInfo(_message.Message):
    __slots__ = ("map_id", "width", "height", "resolution", "origin")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    WIDTH_FIELD_NUMBER: _ClassVar[int]
    HEIGHT_FIELD_NUMBER: _ClassVar[int]
    RESOLUTION_FIELD_NUMBER: _ClassVar[int]
    ORIGIN_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    width: int
    height: int
    resolution: float
    origin: Pose
    def __init__(self, map_id: _Optional[str] = ..., width: _Optional[int] = ..., height: _Optional[int] = ..., resolution: _Optional[float] = ..., origin: _Optional[_Union[Pose, _Mapping]] = ...) -> None: ...

class Scan(_message.Message):
    __slots__ = ("ranges", "angle_min", "angle_increment", "range_max", "no_hit")
    RANGES_FIELD_NUMBER: _ClassVar[int]
    ANGLE_MIN_FIELD_NUMBER: _ClassVar[int]
    ANGLE_INCREMENT_FIELD_NUMBER: _ClassVar[int]
    RANGE_MAX_FIELD_NUMBER: _ClassVar[int]
    NO_HIT_FIELD_NUMBER: _ClassVar[int]
    ranges: _containers.RepeatedScalarFieldContainer[float]
    angle_min: float
    angle_increment: float
    range_max: float
    no_hit: _containers.RepeatedScalarFieldContainer[int]
    def __init__(self, ranges: _Optional[_Iterable[float]] = ..., angle_min: _Optional[float] = ..., angle_increment: _Optional[float] = ..., range_max: _Optional[float] = ..., no_hit: _Optional[_Iterable[int]] = ...) -> None: ...

class LocalizeRequest(_message.Message):
    __slots__ = ("map_id", "map", "scan", "num_samples", "steps", "seed", "model", "return_samples", "selection", "deadline_ms")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    MAP_FIELD_NUMBER: _ClassVar[int]
    SCAN_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    RETURN_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    SELECTION_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MS_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    map: Map
    scan: Scan
    num_samples: int
    steps: int
    seed: int
    model: str
    return_samples: bool
    selection: str
    deadline_ms: float
    def __init__(self, map_id: _Optional[str] = ..., map: _Optional[_Union[Map, _Mapping]] = ..., scan: _Optional[_Union[Scan, _Mapping]] = ..., num_samples: _Optional[int] = ..., steps: _Optional[int] = ..., seed: _Optional[int] = ..., model: _Optional[str] = ..., return_samples: _Optional[bool] = ..., selection: _Optional[str] = ..., deadline_ms: _Optional[float] = ...) -> None: ...

class Spread(_message.Message):
    __slots__ = ("x", "y", "theta")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ...) -> None: ...

class Mode(_message.Message):
    __slots__ = ("x", "y", "theta", "weight", "spread")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    WEIGHT_FIELD_NUMBER: _ClassVar[int]
    SPREAD_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    weight: float
    spread: Spread
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ..., weight: _Optional[float] = ..., spread: _Optional[_Union[Spread, _Mapping]] = ...) -> None: ...

class Degraded(_message.Message):
    __slots__ = ("steps", "num_samples")
    STEPS_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    steps: int
    num_samples: int
    def __init__(self, steps: _Optional[int] = ..., num_samples: _Optional[int] = ...) -> None: ...

class WeightedPose(_message.Message):
    __slots__ = ("x", "y", "theta", "density")
    X_FIELD_NUMBER: _ClassVar[int]
    Y_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    DENSITY_FIELD_NUMBER: _ClassVar[int]
    x: float
    y: float
    theta: float
    density: float
    def __init__(self, x: _Optional[float] = ..., y: _Optional[float] = ..., theta: _Optional[float] = ..., density: _Optional[float] = ...) -> None: ...

class LocalizeResponse(_message.Message):
    __slots__ = ("pose", "samples", "model", "timing_ms", "modes", "confidence", "degraded")
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    POSE_FIELD_NUMBER: _ClassVar[int]
    SAMPLES_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    DEGRADED_FIELD_NUMBER: _ClassVar[int]
    pose: Pose
    samples: _containers.RepeatedCompositeFieldContainer[WeightedPose]
    model: str
    timing_ms: _containers.ScalarMap[str, float]
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    confidence: float
    degraded: Degraded
    def __init__(self, pose: _Optional[_Union[Pose, _Mapping]] = ..., samples: _Optional[_Iterable[_Union[WeightedPose, _Mapping]]] = ..., model: _Optional[str] = ..., timing_ms: _Optional[_Mapping[str, float]] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ..., confidence: _Optional[float] = ..., degraded: _Optional[_Union[Degraded, _Mapping]] = ...) -> None: ...

class GoalTolerance(_message.Message):
    __slots__ = ("xy", "theta")
    XY_FIELD_NUMBER: _ClassVar[int]
    THETA_FIELD_NUMBER: _ClassVar[int]
    xy: float
    theta: float
    def __init__(self, xy: _Optional[float] = ..., theta: _Optional[float] = ...) -> None: ...

class PlanRequest(_message.Message):
    __slots__ = ("map_id", "map", "scan", "goal", "num_samples", "steps", "seed", "model", "return_candidates", "selection", "robot_radius", "deadline_ms", "goal_tolerance", "return_mode_paths")
    MAP_ID_FIELD_NUMBER: _ClassVar[int]
    MAP_FIELD_NUMBER: _ClassVar[int]
    SCAN_FIELD_NUMBER: _ClassVar[int]
    GOAL_FIELD_NUMBER: _ClassVar[int]
    NUM_SAMPLES_FIELD_NUMBER: _ClassVar[int]
    STEPS_FIELD_NUMBER: _ClassVar[int]
    SEED_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    RETURN_CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    SELECTION_FIELD_NUMBER: _ClassVar[int]
    ROBOT_RADIUS_FIELD_NUMBER: _ClassVar[int]
    DEADLINE_MS_FIELD_NUMBER: _ClassVar[int]
    GOAL_TOLERANCE_FIELD_NUMBER: _ClassVar[int]
    RETURN_MODE_PATHS_FIELD_NUMBER: _ClassVar[int]
    map_id: str
    map: Map
    scan: Scan
    goal: Pose
    num_samples: int
    steps: int
    seed: int
    model: str
    return_candidates: bool
    selection: str
    robot_radius: float
    deadline_ms: float
    goal_tolerance: GoalTolerance
    return_mode_paths: bool
    def __init__(self, map_id: _Optional[str] = ..., map: _Optional[_Union[Map, _Mapping]] = ..., scan: _Optional[_Union[Scan, _Mapping]] = ..., goal: _Optional[_Union[Pose, _Mapping]] = ..., num_samples: _Optional[int] = ..., steps: _Optional[int] = ..., seed: _Optional[int] = ..., model: _Optional[str] = ..., return_candidates: _Optional[bool] = ..., selection: _Optional[str] = ..., robot_radius: _Optional[float] = ..., deadline_ms: _Optional[float] = ..., goal_tolerance: _Optional[_Union[GoalTolerance, _Mapping]] = ..., return_mode_paths: _Optional[bool] = ...) -> None: ...

class Path(_message.Message):
    __slots__ = ("poses",)
    POSES_FIELD_NUMBER: _ClassVar[int]
    poses: _containers.RepeatedCompositeFieldContainer[Pose]
    def __init__(self, poses: _Optional[_Iterable[_Union[Pose, _Mapping]]] = ...) -> None: ...

class PlanResponse(_message.Message):
    __slots__ = ("path", "start", "collision_free", "candidates", "model", "timing_ms", "modes", "confidence", "degraded", "mode_paths")
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    PATH_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_FIELD_NUMBER: _ClassVar[int]
    CANDIDATES_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    DEGRADED_FIELD_NUMBER: _ClassVar[int]
    MODE_PATHS_FIELD_NUMBER: _ClassVar[int]
    path: _containers.RepeatedCompositeFieldContainer[Pose]
    start: Pose
    collision_free: bool
    candidates: _containers.RepeatedCompositeFieldContainer[Path]
    model: str
    timing_ms: _containers.ScalarMap[str, float]
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    confidence: float
    degraded: Degraded
    mode_paths: _containers.RepeatedCompositeFieldContainer[Path]
    def __init__(self, path: _Optional[_Iterable[_Union[Pose, _Mapping]]] = ..., start: _Optional[_Union[Pose, _Mapping]] = ..., collision_free: _Optional[bool] = ..., candidates: _Optional[_Iterable[_Union[Path, _Mapping]]] = ..., model: _Optional[str] = ..., timing_ms: _Optional[_Mapping[str, float]] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ..., confidence: _Optional[float] = ..., degraded: _Optional[_Union[Degraded, _Mapping]] = ..., mode_paths: _Optional[_Iterable[_Union[Path, _Mapping]]] = ...) -> None: ...

class Odometry(_message.Message):
    __slots__ = ("dx", "dy", "dtheta")
    DX_FIELD_NUMBER: _ClassVar[int]
    DY_FIELD_NUMBER: _ClassVar[int]
    DTHETA_FIELD_NUMBER: _ClassVar[int]
    dx: float
    dy: float
    dtheta: float
    def __init__(self, dx: _Optional[float] = ..., dy: _Optional[float] = ..., dtheta: _Optional[float] = ...) -> None: ...

class ReplanStep(_message.Message):
    __slots__ = ("scan", "odometry")
    SCAN_FIELD_NUMBER: _ClassVar[int]
    ODOMETRY_FIELD_NUMBER: _ClassVar[int]
    scan: Scan
    odometry: Odometry
    def __init__(self, scan: _Optional[_Union[Scan, _Mapping]] = ..., odometry: _Optional[_Union[Odometry, _Mapping]] = ...) -> None: ...

class ReplanRequest(_message.Message):
    __slots__ = ("open", "step")
    OPEN_FIELD_NUMBER: _ClassVar[int]
    STEP_FIELD_NUMBER: _ClassVar[int]
    open: PlanRequest
    step: ReplanStep
    def __init__(self, open: _Optional[_Union[PlanRequest, _Mapping]] = ..., step: _Optional[_Union[ReplanStep, _Mapping]] = ...) -> None: ...

class ReplanResponse(_message.Message):
    __slots__ = ("session_id", "seq", "path", "start", "collision_free", "model", "timing_ms", "warm_start", "modes", "confidence", "distance_to_goal", "arrived", "relocalized", "degraded")
    class TimingMsEntry(_message.Message):
        __slots__ = ("key", "value")
        KEY_FIELD_NUMBER: _ClassVar[int]
        VALUE_FIELD_NUMBER: _ClassVar[int]
        key: str
        value: float
        def __init__(self, key: _Optional[str] = ..., value: _Optional[float] = ...) -> None: ...
    SESSION_ID_FIELD_NUMBER: _ClassVar[int]
    SEQ_FIELD_NUMBER: _ClassVar[int]
    PATH_FIELD_NUMBER: _ClassVar[int]
    START_FIELD_NUMBER: _ClassVar[int]
    COLLISION_FREE_FIELD_NUMBER: _ClassVar[int]
    MODEL_FIELD_NUMBER: _ClassVar[int]
    TIMING_MS_FIELD_NUMBER: _ClassVar[int]
    WARM_START_FIELD_NUMBER: _ClassVar[int]
    MODES_FIELD_NUMBER: _ClassVar[int]
    CONFIDENCE_FIELD_NUMBER: _ClassVar[int]
    DISTANCE_TO_GOAL_FIELD_NUMBER: _ClassVar[int]
    ARRIVED_FIELD_NUMBER: _ClassVar[int]
    RELOCALIZED_FIELD_NUMBER: _ClassVar[int]
    DEGRADED_FIELD_NUMBER: _ClassVar[int]
    session_id: str
    seq: int
    path: _containers.RepeatedCompositeFieldContainer[Pose]
    start: Pose
    collision_free: bool
    model: str
    timing_ms: _containers.ScalarMap[str, float]
    warm_start: bool
    modes: _containers.RepeatedCompositeFieldContainer[Mode]
    confidence: float
    distance_to_goal: float
    arrived: bool
    relocalized: bool
    degraded: Degraded
    def __init__(self, session_id: _Optional[str] = ..., seq: _Optional[int] = ..., path: _Optional[_Iterable[_Union[Pose, _Mapping]]] = ..., start: _Optional[_Union[Pose, _Mapping]] = ..., collision_free: _Optional[bool] = ..., model: _Optional[str] = ..., timing_ms: _Optional[_Mapping[str, float]] = ..., warm_start: _Optional[bool] = ..., modes: _Optional[_Iterable[_Union[Mode, _Mapping]]] = ..., confidence: _Optional[float] = ..., distance_to_goal: _Optional[float] = ..., arrived: _Optional[bool] = ..., relocalized: _Optional[bool] = ..., degraded: _Optional[_Union[Degraded, _Mapping]] = ...) -> None: ...

class ModelInfo(_message.Message):
    __slots__ = ("name", "version", "kind", "map_size", "num_rays", "horizon", "default")
    NAME_FIELD_NUMBER: _ClassVar[int]
    VERSION_FIELD_NUMBER: _ClassVar[int]
    KIND_FIELD_NUMBER: _ClassVar[int]
    MAP_SIZE_FIELD_NUMBER: _ClassVar[int]
    NUM_RAYS_FIELD_NUMBER: _ClassVar[int]
    HORIZON_FIELD_NUMBER: _ClassVar[int]
    DEFAULT_FIELD_NUMBER: _ClassVar[int]
    name: str
    version: str
    kind: str
    map_size: int
    num_rays: int
    horizon: int
    default: bool
    def __init__(self, name: _Optional[str] = ..., version: _Optional[str] = ..., kind: _Optional[str] = ..., map_size: _Optional[int] = ..., num_rays: _Optional[int] = ..., horizon: _Optional[int] = ..., default: _Optional[bool] = ...) -> None: ...

class ListModelsResponse(_message.Message):
    __slots__ = ("models",)
    MODELS_FIELD_NUMBER: _ClassVar[int]
    models: _containers.RepeatedCompositeFieldContainer[ModelInfo]
    def __init__(self, models: _Optional[_Iterable[_Union[ModelInfo, _Mapping]]] = ...) -> None: ...

class Replica(_message.Message):
    __slots__ = ("id", "pid", "node", "maps_cached", "sessions")
    ID_FIELD_NUMBER: _ClassVar[int]
    PID_FIELD_NUMBER: _ClassVar[int]
    NODE_FIELD_NUMBER: _ClassVar[int]
    MAPS_CACHED_FIELD_NUMBER: _ClassVar[int]
    SESSIONS_FIELD_NUMBER: _ClassVar[int]
    id: str
    pid: int
    node: str
    maps_cached: int
    sessions: int
    def __init__(self, id: _Optional[str] = ..., pid: _Optional[int] = ..., node: _Optional[str] = ..., maps_cached: _Optional[int] = ..., sessions: _Optional[int] = ...) -> None: ...

class ListReplicasResponse(_message.Message):
    __slots__ = ("replicas",)
    REPLICAS_FIELD_NUMBER: _ClassVar[int]
    replicas: _containers.RepeatedCompositeFieldContainer[Replica]
    def __init__(self, replicas: _Optional[_Iterable[_Union[Replica, _Mapping]]] = ...) -> None: ...
