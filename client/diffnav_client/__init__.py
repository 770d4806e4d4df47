"""diffnav-client: the Python SDK (REST and gRPC, blocking and asyncio) and the `diffnav-load` tester."""

from diffnav_client.client import AsyncDiffnavClient, AsyncReplanSession, DiffnavClient, ReplanSession
from diffnav_client.errors import DiffnavError
from diffnav_client.maps import load_ros_map, occupancy_grid
from diffnav_client.types import (
    LocalizeResult,
    MapInfo,
    Mode,
    ModelInfo,
    Odometry,
    PlanResult,
    Pose,
    ReplanResult,
    Scan,
    WeightedPose,
)

__all__ = [
    "AsyncDiffnavClient",
    "AsyncReplanSession",
    "DiffnavClient",
    "DiffnavError",
    "LocalizeResult",
    "MapInfo",
    "Mode",
    "ModelInfo",
    "Odometry",
    "PlanResult",
    "Pose",
    "ReplanResult",
    "ReplanSession",
    "Scan",
    "WeightedPose",
    "load_ros_map",
    "occupancy_grid",
]
