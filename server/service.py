"""The transport-neutral request handlers behind REST and gRPC.

Both transports validate a request into the same pydantic model (`diffnav_server.schemas`),
call one method here and get back the contract's JSON-shaped dict, so the two can only
differ in encoding. This layer turns the wire forms of maps into `OccupancyMap`s, caps the
work in flight (429) and owns the engine's lifecycle (loaded in the background: /readyz and
every call say 503 until then); the engine checks samples, steps and sessions itself.
"""

import base64
import binascii
import io
import logging
import math
import os
import socket
import threading
from collections.abc import Callable
from dataclasses import asdict, dataclass

import numpy as np
from diffnav_server import schemas
from diffnav_server.admission import Admission, degraded_field
from diffnav_server.engine.errors import InvalidError, OverloadedError, TooLargeError
from diffnav_server.engine.types import GoalTolerance, Odometry, Pose, Scan

from diffnav.maps import MAX_CELLS, OccupancyMap, from_map_server, from_occupancy_grid

log = logging.getLogger("diffnav.server")


@dataclass(frozen=True)
class Limits:
    """What the API layer refuses before the engine runs (the engine checks samples, steps, map size)."""

    max_body_bytes: int = 96 << 20  # request body, checked before parsing (413 beyond)
    max_in_flight: int = 64  # requests inside the engine at once, both transports (429 beyond)
    max_queue_ms: float = 2000.0  # longest a localize/plan may wait to start (503 at once beyond)
    engine_samples: int = 512  # localize/plan samples running at once; past ~512 rows a stacked call
    # gains nothing (its fixed cost is ~5% of a step), so more at once only makes each one slower


TWO_PI = 2.0 * math.pi


def wrapped(theta: float) -> float:
    """diffnav.se2.wrap_angle on one float, in plain Python: the same IEEE operations (Python's
    float % is fmod with numpy's sign rule), ~20x cheaper than numpy on a scalar, and a replan
    answer wraps ~40 angles (profiled: 9% of the GIL's time at 32 gRPC streams)."""
    theta = math.pi - (math.pi - theta) % TWO_PI
    return theta + TWO_PI if theta <= -math.pi else theta


def pose_dict(p: Pose) -> dict:
    """A pose on the wire: theta wrapped to (-pi, pi] (the models compute in float32)."""
    return {"x": p.x, "y": p.y, "theta": wrapped(float(p.theta))}


def path_list(path) -> list[dict]:
    return [{"x": p.x, "y": p.y, "theta": wrapped(float(p.theta))} for p in path]


def map_info_dict(info) -> dict:
    return {
        "map_id": info.map_id,
        "width": info.width,
        "height": info.height,
        "resolution": info.resolution,
        "origin": pose_dict(info.origin),
    }


def modes_list(modes) -> list[dict]:
    """v1.1 `modes`: each mode's pose, weight and spread per axis."""
    return [
        {
            **pose_dict(m.pose),
            "weight": m.weight,
            "spread": {"x": m.spread.x, "y": m.spread.y, "theta": m.spread.theta},
        }
        for m in modes
    ]


def plan_dict(result) -> dict:
    candidates = None if result.candidates is None else [path_list(c) for c in result.candidates]
    mode_paths = None if result.mode_paths is None else [path_list(p) for p in result.mode_paths]
    return {
        "path": path_list(result.path),
        "start": pose_dict(result.start),
        "collision_free": bool(result.collision_free),
        "candidates": candidates,
        "model": result.model,
        "timing_ms": dict(result.timing_ms),
        "modes": modes_list(result.modes),
        "confidence": float(result.confidence),
        "mode_paths": mode_paths,
        **degraded_field(result),
    }


def replan_dict(result) -> dict:
    return {
        "path": path_list(result.path),
        "start": pose_dict(result.start),
        "collision_free": bool(result.collision_free),
        "seq": int(result.seq),
        "timing_ms": dict(result.timing_ms),
        "warm_start": bool(result.warm_start),
        "modes": modes_list(result.modes),
        "confidence": float(result.confidence),
        "distance_to_goal": float(result.distance_to_goal),
        "arrived": bool(result.arrived),
        "relocalized": bool(result.relocalized),
    }


def maps_cached(engine) -> int:
    """Distinct maps with an encoding in the engine's cache (keys: model ref, encoder, map id)."""
    return len({key[2] for key in engine.cache.cached_keys()})


def local_replica(engine, replica_id: str = "local") -> dict:
    """`GET /v1/cluster`'s entry for an engine in this process."""
    return {
        "id": replica_id,
        "pid": os.getpid(),
        "node": socket.gethostname(),
        "maps_cached": maps_cached(engine),
        "sessions": len(engine.sessions),
    }


def engine_scan(scan: schemas.Scan) -> Scan:
    ranges = np.array([math.nan if r is None else r for r in scan.ranges], dtype=np.float64)  # (R,)
    range_max = math.inf if scan.range_max is None else scan.range_max
    return Scan(
        ranges=ranges, angle_min=scan.angle_min, angle_increment=scan.angle_increment, range_max=range_max
    )


def image_side(raw: bytes) -> int:
    """The longest side of an encoded image, read from its header (no pixels decoded)."""
    from PIL import Image, UnidentifiedImageError

    try:
        return max(Image.open(io.BytesIO(raw)).size)
    except Image.DecompressionBombError as e:  # a header claiming billions of pixels: over MAX_CELLS
        raise TooLargeError(f"map image is too large: {e}") from None
    except (UnidentifiedImageError, OSError, ValueError) as e:
        raise InvalidError(f"image_base64 is not a PGM or PNG image: {e}") from None


def occupancy_map(body) -> OccupancyMap:
    """Either wire form -> an `OccupancyMap` (413 past MAX_CELLS a side, 422 when invalid)."""
    try:
        if isinstance(body, schemas.OccupancyGridMap):
            side = max(body.width, body.height)
            if side <= MAX_CELLS:
                o = body.origin
                return from_occupancy_grid(
                    body.width, body.height, body.resolution, o.x, o.y, body.data, o.theta
                )
        else:
            try:
                # line breaks are allowed, as in MIME base64 (`base64 map.pgm` wraps at 76 columns)
                raw = base64.b64decode("".join(body.image_base64.split()), validate=True)
            except binascii.Error as e:
                raise InvalidError(f"image_base64 is not base64: {e}") from None
            side = image_side(raw)
            if side <= MAX_CELLS:
                return from_map_server(
                    raw, body.resolution, body.origin, body.negate, body.occupied_thresh, body.free_thresh
                )
    except ValueError as e:
        raise InvalidError(f"map: {e}") from None
    raise TooLargeError(f"map is {side} cells a side, at most {MAX_CELLS}")


class Service:
    """One engine behind both transports, with the server's limits and readiness."""

    def __init__(self, load_engine: Callable[[], object], limits: Limits):
        self.limits = limits
        self._load_engine = load_engine
        self._engine = None
        self._load_error: BaseException | None = None
        self._in_flight = threading.BoundedSemaphore(limits.max_in_flight)
        self.admission = Admission(limits.max_queue_ms / 1e3, limits.engine_samples)
        self._loader = threading.Thread(target=self._load, name="engine-loader", daemon=True)

    def start(self) -> None:
        """Load the engine in the background, so /healthz answers while models load."""
        self._loader.start()

    def wait_loaded(self, timeout: float | None = None) -> bool:
        self._loader.join(timeout)
        return self.ready

    def _load(self) -> None:
        try:
            self._engine = self._load_engine()
            log.info("engine loaded", extra={"models": [m.ref for m in self._engine.models()]})
        except Exception as e:  # a server without a model stays up and says so on /readyz
            self._load_error = e
            log.exception("engine failed to load")

    @property
    def ready(self) -> bool:
        return self._engine is not None and bool(self._engine.ready)

    def _check_ready(self) -> None:
        if not self.ready:
            reason = (
                "no model loaded"
                if self._load_error is None
                else f"engine failed to load: {self._load_error}"
            )
            raise OverloadedError(f"not ready: {reason}", retry_after=1.0, http_status=503)

    def _call(self, method: str, *args, deadline_ms: float | None = None, **kwargs):
        """Run one engine method within the in-flight limit (429) once the engine is ready (503),
        admitted by `diffnav_server.admission` (queue bound, deadline: 503, maybe degraded)."""
        self._check_ready()
        if not self._in_flight.acquire(blocking=False):
            raise OverloadedError(
                f"more than {self.limits.max_in_flight} requests in flight", retry_after=1.0
            )
        try:
            with self.admission.admit(method, kwargs, deadline_ms, self._engine.limits) as work:
                return work.report(getattr(self._engine, method)(*args, **work.kwargs))
        finally:
            self._in_flight.release()

    def _map_ref(self, req: schemas.MapRequest):
        return req.map_id if req.map is None else occupancy_map(req.map)

    def _plan_args(self, req: schemas.PlanRequest) -> tuple[tuple, dict]:
        goal = Pose(req.goal.x, req.goal.y, req.goal.theta)
        kwargs = dict(
            num_samples=req.num_samples,
            steps=req.steps,
            seed=req.seed,
            model=req.model,
            return_candidates=req.return_candidates,
            selection=req.selection,
            deadline_ms=req.deadline_ms,
            return_mode_paths=req.return_mode_paths,
            robot_radius=req.robot_radius,
        )
        return (self._map_ref(req), engine_scan(req.scan), goal), kwargs

    def put_map(self, body) -> dict:
        return map_info_dict(self._call("put_map", occupancy_map(body)))

    def get_map(self, map_id: str) -> dict:
        return map_info_dict(self._call("get_map", map_id))

    def delete_map(self, map_id: str) -> None:
        self._call("delete_map", map_id)

    def models(self) -> dict:
        return {"models": [asdict(m) for m in self._call("models")]}

    def localize(self, req: schemas.LocalizeRequest) -> dict:
        result = self._call(
            "localize",
            self._map_ref(req),
            engine_scan(req.scan),
            num_samples=req.num_samples,
            steps=req.steps,
            seed=req.seed,
            model=req.model,
            return_samples=req.return_samples,
            selection=req.selection,
            deadline_ms=req.deadline_ms,
        )
        samples = (
            None
            if result.samples is None
            else [{**pose_dict(p), "density": float(d)} for p, d in result.samples]
        )
        return {
            "pose": pose_dict(result.pose),
            "samples": samples,
            "model": result.model,
            "timing_ms": dict(result.timing_ms),
            "modes": modes_list(result.modes),
            "confidence": float(result.confidence),
            **degraded_field(result),
        }

    def plan(self, req: schemas.PlanRequest) -> dict:
        args, kwargs = self._plan_args(req)
        return plan_dict(self._call("plan", *args, **kwargs))

    def open_session(self, req: schemas.SessionRequest) -> dict:
        args, kwargs = self._plan_args(req)
        tol = req.goal_tolerance
        if tol is not None:
            kwargs["goal_tolerance"] = GoalTolerance(tol.xy, tol.theta)
        session_id, result = self._call("open_session", *args, **kwargs)
        return {
            **plan_dict(result),
            "session_id": session_id,
            "distance_to_goal": float(result.distance_to_goal),
            "arrived": bool(result.arrived),
        }

    def replan(self, session_id: str, req: schemas.ReplanRequest) -> dict:
        odometry = (
            None if req.odometry is None else Odometry(req.odometry.dx, req.odometry.dy, req.odometry.dtheta)
        )
        return replan_dict(self._call("replan", session_id, engine_scan(req.scan), odometry))

    def close_session(self, session_id: str) -> None:
        self._call("close_session", session_id)

    def cluster(self) -> dict:
        """v1.1 `GET /v1/cluster`: the replicas' list, or this process's own entry."""
        self._check_ready()
        cluster = getattr(self._engine, "cluster", None)
        return {"replicas": cluster() if cluster is not None else [local_replica(self._engine)]}

    def stats(self) -> dict:
        return {} if self._engine is None else {**self._engine.stats(), "admission": self.admission.stats()}

    def close(self) -> None:
        if self._engine is not None:
            self._engine.close()
