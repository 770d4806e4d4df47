"""The REST bodies (dicts) <-> the gRPC messages, so both transports share one request/response form."""

import base64

import grpc

from diffnav_client.errors import DiffnavError
from diffnav_client.proto import diffnav_pb2 as pb

CODE_STATUS = {
    "malformed_body": 400,
    "unauthorized": 401,
    "not_found": 404,
    "too_large": 413,
    "invalid": 422,
    "overloaded": 429,
    "unavailable": 503,
    "insufficient_storage": 507,
}
HTTP_STATUS = {
    "INVALID_ARGUMENT": 422,
    "UNAUTHENTICATED": 401,
    "NOT_FOUND": 404,
    "RESOURCE_EXHAUSTED": 429,
    "UNAVAILABLE": 503,
    "DEADLINE_EXCEEDED": 504,
    "CANCELLED": 499,
    "INTERNAL": 500,
    "UNIMPLEMENTED": 501,
}


def pose_msg(d: dict) -> pb.Pose:
    return pb.Pose(x=d["x"], y=d["y"], theta=d.get("theta", 0.0))


def map_msg(d: dict) -> pb.Map:
    if "image_base64" in d:
        fields = {k: d[k] for k in ("negate", "occupied_thresh", "free_thresh") if k in d}
        return pb.Map(
            map_server=pb.MapServerMap(
                image=base64.b64decode(d["image_base64"]),
                resolution=d["resolution"],
                origin=d["origin"],
                **fields,
            )
        )
    return pb.Map(
        grid=pb.OccupancyGrid(
            width=d["width"],
            height=d["height"],
            resolution=d["resolution"],
            origin=pose_msg(d["origin"]),
            data=d["data"],
        )
    )


def scan_msg(d: dict) -> pb.Scan:
    ranges = [0.0 if r is None else r for r in d["ranges"]]
    no_hit = [k for k, r in enumerate(d["ranges"]) if r is None]
    extra = {k: d[k] for k in ("angle_increment", "range_max") if d.get(k) is not None}
    return pb.Scan(ranges=ranges, angle_min=d.get("angle_min", 0.0), no_hit=no_hit, **extra)


def _map_ref(d: dict) -> dict:
    return {"map_id": d["map_id"]} if d.get("map_id") is not None else {"map": map_msg(d["map"])}


def _optional(d: dict) -> dict:
    keys = ("num_samples", "steps", "seed", "model", "selection", "deadline_ms")
    return {k: d[k] for k in keys if d.get(k) is not None}


def localize_msg(d: dict) -> pb.LocalizeRequest:
    return pb.LocalizeRequest(
        scan=scan_msg(d["scan"]), return_samples=d.get("return_samples", False), **_map_ref(d), **_optional(d)
    )


def plan_msg(d: dict) -> pb.PlanRequest:
    tol = d.get("goal_tolerance")
    extra = {} if tol is None else {"goal_tolerance": pb.GoalTolerance(**tol)}
    if d.get("robot_radius") is not None:
        extra["robot_radius"] = d["robot_radius"]
    return pb.PlanRequest(
        scan=scan_msg(d["scan"]),
        goal=pose_msg(d["goal"]),
        return_candidates=d.get("return_candidates", False),
        return_mode_paths=d.get("return_mode_paths", False),
        **_map_ref(d),
        **_optional(d),
        **extra,
    )


def step_msg(d: dict) -> pb.ReplanRequest:
    odometry = d.get("odometry")
    step = pb.ReplanStep(
        scan=scan_msg(d["scan"]), odometry=None if odometry is None else pb.Odometry(**odometry)
    )
    return pb.ReplanRequest(step=step)


def pose_dict(p) -> dict:
    return {"x": p.x, "y": p.y, "theta": p.theta}


def map_info_dict(m: pb.MapInfo) -> dict:
    return {
        "map_id": m.map_id,
        "width": m.width,
        "height": m.height,
        "resolution": m.resolution,
        "origin": pose_dict(m.origin),
    }


def degraded_dict(m) -> dict | None:
    if not m.HasField("degraded"):
        return None
    return {"steps": m.degraded.steps, "num_samples": m.degraded.num_samples}


def modes_list(m) -> list[dict]:
    return [
        {
            **pose_dict(k),
            "weight": k.weight,
            "spread": {"x": k.spread.x, "y": k.spread.y, "theta": k.spread.theta},
        }
        for k in m.modes
    ]


def localize_dict(m: pb.LocalizeResponse) -> dict:
    samples = [{**pose_dict(s), "density": s.density} for s in m.samples] or None
    return {
        "pose": pose_dict(m.pose),
        "samples": samples,
        "model": m.model,
        "timing_ms": dict(m.timing_ms),
        "modes": modes_list(m),
        "confidence": m.confidence,
        "degraded": degraded_dict(m),
    }


def plan_dict(m: pb.PlanResponse) -> dict:
    candidates = [[pose_dict(p) for p in c.poses] for c in m.candidates] or None
    mode_paths = [[pose_dict(p) for p in c.poses] for c in m.mode_paths] or None
    return {
        "path": [pose_dict(p) for p in m.path],
        "start": pose_dict(m.start),
        "collision_free": m.collision_free,
        "candidates": candidates,
        "model": m.model,
        "timing_ms": dict(m.timing_ms),
        "modes": modes_list(m),
        "confidence": m.confidence,
        "mode_paths": mode_paths,
        "degraded": degraded_dict(m),
    }


def replan_dict(m: pb.ReplanResponse) -> dict:
    return {
        "path": [pose_dict(p) for p in m.path],
        "start": pose_dict(m.start),
        "collision_free": m.collision_free,
        "seq": m.seq,
        "timing_ms": dict(m.timing_ms),
        "warm_start": m.warm_start,
        "session_id": m.session_id,
        "model": m.model,
        "candidates": None,
        "modes": modes_list(m),
        "confidence": m.confidence,
        "distance_to_goal": m.distance_to_goal,
        "arrived": m.arrived,
        "relocalized": m.relocalized,
        "degraded": degraded_dict(m),
    }


def models_dict(m: pb.ListModelsResponse) -> dict:
    return {
        "models": [
            {
                "name": i.name,
                "version": i.version,
                "kind": i.kind,
                "map_size": i.map_size,
                "num_rays": i.num_rays,
                "horizon": i.horizon,
                "default": i.default,
            }
            for i in m.models
        ]
    }


def rpc_error(e: grpc.RpcError) -> DiffnavError:
    """A failed RPC -> DiffnavError with the server's error code (trailing metadata) and HTTP-like status."""
    metadata = dict(e.trailing_metadata() or ())
    name = e.code().name
    retry_after = metadata.get("retry-after")
    code = metadata.get("diffnav-error-code", name.lower())
    status = CODE_STATUS.get(code, HTTP_STATUS.get(name, 500))
    return DiffnavError(
        status, code, e.details() or "", None if retry_after is None else float(retry_after), grpc_status=name
    )
