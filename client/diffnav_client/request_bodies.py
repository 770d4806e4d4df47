"""The request bodies of every call, in their REST form (dicts); the gRPC transport encodes the
same dicts (diffnav_client.grpc_codec), so both clients and both transports build them here.
"""

from pathlib import Path

from diffnav_client.maps import load_ros_map
from diffnav_client.types import Odometry, pose_dict, scan_dict


def map_body(map_) -> dict:
    """A map dict in either wire form, or the path of a ROS map YAML."""
    return (
        load_ros_map(map_) if isinstance(map_, str | Path) and str(map_).endswith((".yaml", ".yml")) else map_
    )


def _map_ref(map_) -> dict:
    return (
        {"map_id": map_}
        if isinstance(map_, str) and not map_.endswith((".yaml", ".yml"))
        else {"map": map_body(map_)}
    )


def localize_body(
    map_,
    scan,
    num_samples=64,
    steps=10,
    seed=None,
    model=None,
    return_samples=False,
    selection=None,
    deadline_ms=None,
) -> dict:
    """`selection`: None (the server's default, "posterior"), "kde" (the paper's rule) or "scan" (the
    sample the scan fits best); `deadline_ms`: answer within it (fewer steps or samples, said in the
    answer's `degraded`)."""
    return {
        **_map_ref(map_),
        "scan": scan_dict(scan),
        "num_samples": num_samples,
        "steps": steps,
        "seed": seed,
        "model": model,
        "return_samples": return_samples,
        "selection": selection,
        "deadline_ms": deadline_ms,
    }


def plan_body(
    map_,
    scan,
    goal,
    num_samples=64,
    steps=5,
    seed=None,
    model=None,
    return_candidates=False,
    selection=None,
    deadline_ms=None,
    return_mode_paths=False,
    goal_tolerance=None,
    robot_radius=0.0,
) -> dict:
    """Also the body that opens a session: `goal_tolerance` {"xy": m, "theta": rad|None} is a
    session's (None: the server's default, 2% of the map's longer side). `robot_radius` (m): the
    path keeps that far from every obstacle cell."""
    extra = {} if goal_tolerance is None else {"goal_tolerance": dict(goal_tolerance)}
    return {
        **_map_ref(map_),
        "scan": scan_dict(scan),
        "goal": pose_dict(goal),
        "num_samples": num_samples,
        "steps": steps,
        "seed": seed,
        "model": model,
        "return_candidates": return_candidates,
        "selection": selection,
        "deadline_ms": deadline_ms,
        "return_mode_paths": return_mode_paths,
        "robot_radius": robot_radius,
        **extra,
    }


def replan_body(scan, odometry: Odometry | dict | None = None) -> dict:
    odometry = odometry.to_dict() if isinstance(odometry, Odometry) else odometry
    return {"scan": scan_dict(scan), "odometry": odometry}
