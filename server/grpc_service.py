"""The gRPC API: `diffnav.v1.Navigation` over `Service`, plus the standard health and reflection
services. Each message is turned into the REST body's dict and validated by the same pydantic
model, so a request means the same and fails the same way over both transports.
"""

import base64
import contextlib
import functools
import logging
import threading
import time
from concurrent import futures

import grpc
from diffnav_server import schemas
from diffnav_server.auth import TokenCheck, TokenInterceptor
from diffnav_server.engine.errors import EngineError
from diffnav_server.metrics import Metrics
from diffnav_server.proto import diffnav_pb2 as pb
from diffnav_server.proto import diffnav_pb2_grpc as pb_grpc
from diffnav_server.rest import validation_message
from diffnav_server.service import Service
from google.protobuf.message import DecodeError
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection
from pydantic import TypeAdapter, ValidationError

log = logging.getLogger("diffnav.server.grpc")

SERVICE_NAME = pb.DESCRIPTOR.services_by_name["Navigation"].full_name
MAP_BODY = TypeAdapter(schemas.MapBody)  # validates a map as the REST route does
GRPC_STATUS = {
    400: grpc.StatusCode.INVALID_ARGUMENT,
    404: grpc.StatusCode.NOT_FOUND,
    413: grpc.StatusCode.RESOURCE_EXHAUSTED,
    422: grpc.StatusCode.INVALID_ARGUMENT,
    429: grpc.StatusCode.RESOURCE_EXHAUSTED,
    503: grpc.StatusCode.UNAVAILABLE,
    507: grpc.StatusCode.RESOURCE_EXHAUSTED,  # the data directory is full
}


class RequestError(Exception):
    """A message that cannot be turned into a request body (422)."""


# --- proto -> the REST body's dict ------------------------------------------------------------


def pose_body(p: pb.Pose) -> dict:
    return {"x": p.x, "y": p.y, "theta": p.theta}


def map_body(m: pb.Map) -> dict:
    form = m.WhichOneof("form")
    if form == "grid":
        g = m.grid
        return {
            "width": g.width,
            "height": g.height,
            "resolution": g.resolution,
            "origin": pose_body(g.origin),
            "data": list(g.data),
        }
    if form == "map_server":
        s = m.map_server
        body = {
            "image_base64": base64.b64encode(s.image).decode(),
            "resolution": s.resolution,
            "origin": list(s.origin),
            "negate": s.negate,
        }
        for name in ("occupied_thresh", "free_thresh"):
            if s.HasField(name):
                body[name] = getattr(s, name)
        return body
    raise RequestError("map: set grid or map_server")


def scan_body(s: pb.Scan) -> dict:
    ranges: list = list(s.ranges)
    for k in s.no_hit:
        if k >= len(ranges):
            raise RequestError(f"scan.no_hit: index {k} past the {len(ranges)} ranges")
        ranges[k] = None
    body = {"ranges": ranges, "angle_min": s.angle_min}
    for name in ("angle_increment", "range_max"):
        if s.HasField(name):
            body[name] = getattr(s, name)
    return body


def request_body(req, fields: tuple[str, ...]) -> dict:
    """A LocalizeRequest/PlanRequest -> its REST body: map reference, scan and the optional fields set."""
    ref = req.WhichOneof("map_ref")
    body = {"scan": scan_body(req.scan)}
    if ref == "map_id":
        body["map_id"] = req.map_id
    elif ref == "map":
        body["map"] = map_body(req.map)
    for name in fields:
        if req.HasField(name):
            body[name] = getattr(req, name)
    return body


def plan_body(req: pb.PlanRequest) -> dict:
    body = request_body(
        req, ("num_samples", "steps", "seed", "model", "selection", "deadline_ms", "robot_radius")
    )
    if req.HasField("goal"):
        body["goal"] = pose_body(req.goal)
    if req.HasField("goal_tolerance"):
        tol = req.goal_tolerance
        body["goal_tolerance"] = {"xy": tol.xy, **({"theta": tol.theta} if tol.HasField("theta") else {})}
    body["return_candidates"] = req.return_candidates
    body["return_mode_paths"] = req.return_mode_paths
    return body


def localize_body(req: pb.LocalizeRequest) -> dict:
    return {
        **request_body(req, ("num_samples", "steps", "seed", "model", "selection", "deadline_ms")),
        "return_samples": req.return_samples,
    }


def replan_body(step: pb.ReplanStep) -> dict:
    body = {"scan": scan_body(step.scan)}
    if step.HasField("odometry"):
        body["odometry"] = {"dx": step.odometry.dx, "dy": step.odometry.dy, "dtheta": step.odometry.dtheta}
    return body


# --- the contract's dicts -> proto ----------------------------------------------------------
# The response dicts have the messages' field names, so they go in as they are: protobuf builds
# a pose, mode or sample from its dict (a replan's answer in 14 us instead of 68 us through one
# message object per pose, copied into its repeated field).


def map_info_msg(d: dict) -> pb.MapInfo:
    fields = ("map_id", "width", "height", "resolution", "origin")
    return pb.MapInfo(**{k: d[k] for k in fields})


def paths_msg(paths) -> list[dict]:
    return [{"poses": c} for c in paths or ()]


def plan_msg(d: dict) -> pb.PlanResponse:
    return pb.PlanResponse(
        path=d["path"],
        start=d["start"],
        collision_free=d["collision_free"],
        candidates=paths_msg(d["candidates"]),
        model=d["model"],
        timing_ms=d["timing_ms"],
        modes=d["modes"],
        confidence=d["confidence"],
        degraded=d.get("degraded"),
        mode_paths=paths_msg(d["mode_paths"]),
    )


def localize_msg(d: dict) -> pb.LocalizeResponse:
    return pb.LocalizeResponse(
        pose=d["pose"],
        samples=d["samples"] or (),
        model=d["model"],
        timing_ms=d["timing_ms"],
        modes=d["modes"],
        confidence=d["confidence"],
        degraded=d.get("degraded"),
    )


def replan_msg(d: dict, session_id: str, model: str) -> pb.ReplanResponse:
    return pb.ReplanResponse(
        session_id=session_id,
        seq=d.get("seq", 0),
        path=d["path"],
        start=d["start"],
        collision_free=d["collision_free"],
        model=model,
        timing_ms=d["timing_ms"],
        warm_start=d.get("warm_start", False),
        modes=d["modes"],
        confidence=d["confidence"],
        distance_to_goal=d["distance_to_goal"],
        arrived=d["arrived"],
        relocalized=d.get("relocalized", False),
        degraded=d.get("degraded"),
    )


def error_status(exc: Exception) -> tuple[grpc.StatusCode, str, str]:
    """The gRPC status, the contract's error code and the message matching the REST error."""
    if isinstance(exc, EngineError):
        status, code, message = exc.http_status, exc.code, exc.message
    elif isinstance(exc, ValidationError):
        status, code, message = 422, "invalid", validation_message(exc.errors())
    elif isinstance(exc, RequestError):
        status, code, message = 422, "invalid", str(exc)
    else:
        log.error("unhandled error", exc_info=exc)
        status, code, message = 500, "internal", f"internal error: {type(exc).__name__}"
    return GRPC_STATUS.get(status, grpc.StatusCode.INTERNAL), code, message


def abort(context: grpc.ServicerContext, exc: Exception, status: grpc.StatusCode, code: str, message: str):
    """Finish the RPC with `status`; the error code and any Retry-After travel as trailing metadata."""
    metadata = [("diffnav-error-code", code)]
    if getattr(exc, "retry_after", None) is not None:
        metadata.append(("retry-after", str(max(1, round(exc.retry_after)))))
    context.set_trailing_metadata(metadata)
    context.abort(status, message)


class Undecodable:
    """Request bytes that are no message of the method's type."""

    def __init__(self, error: DecodeError):
        self.error = error


def lenient(deserializer):
    """`deserializer`, handing back an `Undecodable` where it would raise."""

    def parse(raw: bytes):
        try:
            return deserializer(raw)
        except DecodeError as e:
            return Undecodable(e)

    return parse


def decoded(request, context):
    """`request`, or the RPC ends INVALID_ARGUMENT with the REST 400's code."""
    if isinstance(request, Undecodable):
        message = f"the request is not a valid protobuf message: {request.error}"
        abort(context, request.error, grpc.StatusCode.INVALID_ARGUMENT, "malformed_body", message)
    return request


class MalformedRequests(grpc.ServerInterceptor):
    """INVALID_ARGUMENT for request bytes that do not parse, on every method: grpc's own answer is
    INTERNAL ("Exception deserializing request!"), which reads as a server fault."""

    def intercept_service(self, continuation, handler_call_details):
        handler = continuation(handler_call_details)
        if handler is None or handler.request_deserializer is None:
            return handler
        kind = ("stream_" if handler.request_streaming else "unary_") + (
            "stream" if handler.response_streaming else "unary"
        )
        behavior = getattr(handler, kind)
        if handler.request_streaming:

            def checked(requests, context):
                return behavior((decoded(r, context) for r in requests), context)

        else:

            def checked(request, context):
                return behavior(decoded(request, context), context)

        return handler._replace(request_deserializer=lenient(handler.request_deserializer), **{kind: checked})


class NavigationServicer(pb_grpc.NavigationServicer):
    def __init__(self, service: Service, metrics: Metrics):
        self.service = service
        self.metrics = metrics

    def _unary(self, endpoint: str, context, handle):
        """Run `handle()` (one unary call or one Replan message), aborting with the error's status,
        and record it in the metrics."""
        start = time.perf_counter()
        status = "OK"
        try:
            return handle()
        except Exception as exc:
            code, *error = error_status(exc)
            status = code.name
            abort(context, exc, code, *error)
        finally:
            self.metrics.observe("grpc", endpoint, status, time.perf_counter() - start)

    def PutMap(self, request, context):
        return self._unary(
            "PutMap",
            context,
            lambda: map_info_msg(self.service.put_map(MAP_BODY.validate_python(map_body(request)))),
        )

    def GetMap(self, request, context):
        return self._unary("GetMap", context, lambda: map_info_msg(self.service.get_map(request.map_id)))

    def DeleteMap(self, request, context):
        def delete():
            self.service.delete_map(request.map_id)
            return pb.Empty()

        return self._unary("DeleteMap", context, delete)

    def ListModels(self, request, context):
        return self._unary(
            "ListModels",
            context,
            lambda: pb.ListModelsResponse(
                models=[pb.ModelInfo(**m) for m in self.service.models()["models"]]
            ),
        )

    def ListReplicas(self, request, context):
        """v1.1, as GET /v1/cluster: the serving processes (one entry for a single process)."""
        return self._unary(
            "ListReplicas",
            context,
            lambda: pb.ListReplicasResponse(
                replicas=[
                    pb.Replica(**{k: r[k] for k in ("id", "pid", "node", "maps_cached", "sessions")})
                    for r in self.service.cluster()["replicas"]
                ]
            ),
        )

    def Localize(self, request, context):
        return self._unary(
            "Localize",
            context,
            lambda: localize_msg(
                self.service.localize(schemas.LocalizeRequest.model_validate(localize_body(request)))
            ),
        )

    def Plan(self, request, context):
        return self._unary(
            "Plan",
            context,
            lambda: plan_msg(self.service.plan(schemas.PlanRequest.model_validate(plan_body(request)))),
        )

    def Replan(self, request_iterator, context):
        """One session per stream: opened by the first message, closed when the stream ends or breaks."""
        session = {"id": None, "model": ""}
        closed = threading.Lock()

        def close_session():
            if session["id"] is not None and closed.acquire(blocking=False):
                with contextlib.suppress(EngineError):  # already expired or closed
                    self.service.close_session(session["id"])

        def handle(message) -> pb.ReplanResponse:
            kind = message.WhichOneof("message")
            if session["id"] is None:
                if kind != "open":
                    raise RequestError("the first message of a Replan stream must be `open`")
                result = self.service.open_session(
                    schemas.SessionRequest.model_validate(plan_body(message.open))
                )
                session.update(id=result["session_id"], model=result["model"])
            else:
                if kind != "step":
                    raise RequestError("the session is open: send `step` messages")
                result = self.service.replan(
                    session["id"], schemas.ReplanRequest.model_validate(replan_body(message.step))
                )
            return replan_msg(result, session["id"], session["model"])

        context.add_callback(close_session)
        try:
            for message in request_iterator:
                yield self._unary("Replan", context, functools.partial(handle, message))
        finally:
            close_session()


def create_grpc_server(
    service: Service,
    metrics: Metrics,
    address: str,
    max_workers: int,
    max_message_bytes: int,
    access: TokenCheck | None = None,
    credentials: grpc.ServerCredentials | None = None,
) -> tuple[grpc.Server, health.HealthServicer, int]:
    """Navigation + health (NOT_SERVING until `mark_serving`) + reflection, bound to `address`;
    with `access` every method but health needs the token, with `credentials` the port serves TLS.

    Each open Replan stream holds one worker thread, so `max_workers` caps streams plus unary calls;
    past it new RPCs get RESOURCE_EXHAUSTED instead of queueing.
    """
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=max_workers, thread_name_prefix="grpc"),
        maximum_concurrent_rpcs=max_workers,
        interceptors=(*(() if access is None else (TokenInterceptor(access),)), MalformedRequests()),
        options=[
            ("grpc.max_receive_message_length", max_message_bytes),
            ("grpc.max_send_message_length", max_message_bytes),
            ("grpc.so_reuseport", 0),
        ],
    )
    pb_grpc.add_NavigationServicer_to_server(NavigationServicer(service, metrics), server)
    health_servicer = health.HealthServicer()
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.NOT_SERVING)
    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME),
        server,
    )
    port = (
        server.add_insecure_port(address)
        if credentials is None
        else server.add_secure_port(address, credentials)
    )
    if port == 0:
        raise OSError(f"cannot bind gRPC to {address}")
    return server, health_servicer, port


def mark_serving(health_servicer: health.HealthServicer, serving: bool) -> None:
    status = health_pb2.HealthCheckResponse.SERVING if serving else health_pb2.HealthCheckResponse.NOT_SERVING
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, status)
