"""The inference engine behind REST and gRPC (numpy + onnxruntime; never imports torch)."""

from diffnav_server.engine.engine import Engine, EngineLimits
from diffnav_server.engine.errors import (
    EngineError,
    InvalidError,
    NotFoundError,
    OverloadedError,
    TooLargeError,
)
from diffnav_server.engine.types import (
    LocalizeResult,
    MapInfo,
    ModelInfo,
    Odometry,
    PlanResult,
    Pose,
    ReplanResult,
    Scan,
)

__all__ = [
    "Engine",
    "EngineError",
    "EngineLimits",
    "InvalidError",
    "LocalizeResult",
    "MapInfo",
    "ModelInfo",
    "NotFoundError",
    "Odometry",
    "OverloadedError",
    "PlanResult",
    "Pose",
    "ReplanResult",
    "Scan",
    "TooLargeError",
]
