"""The inference engine behind REST and gRPC (numpy + onnxruntime; never imports torch)."""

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


def __getattr__(name: str):
    """Engine and EngineLimits on first use: the model registry loads graphs through this
    package's backends, and the engine imports the registry, so importing the registry first
    (`from diffnav_server.registry import Registry`) must not import the engine."""
    if name in ("Engine", "EngineLimits"):
        from diffnav_server.engine import engine

        return getattr(engine, name)
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")
