"""The REST API (FastAPI): the contract's routes over `Service`, its error body for every error
(FastAPI's own included), a body size cap enforced before parsing, and per-request metrics/logs.

Route handlers are plain `def`s: FastAPI runs them in its threadpool, so concurrent requests
reach the engine's dynamic batcher together.
"""

import json
import logging
import math
import time
from typing import Annotated

from diffnav_server import schemas
from diffnav_server.auth import BearerAuth, TokenCheck
from diffnav_server.console_routes import mount_console
from diffnav_server.engine.errors import EngineError
from diffnav_server.metrics import Metrics
from diffnav_server.service import Service
from fastapi import Body, FastAPI, Request, Response
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse, PlainTextResponse
from fastapi.routing import APIRoute
from prometheus_client import CONTENT_TYPE_LATEST, generate_latest
from starlette.exceptions import HTTPException
from starlette.routing import Match

log = logging.getLogger("diffnav.server.rest")

HTTP_CODES = {
    400: "malformed_body",
    404: "not_found",
    405: "method_not_allowed",
    413: "too_large",
    415: "unsupported_media_type",
    422: "invalid",
    429: "overloaded",
    503: "unavailable",
}


def error_response(status: int, code: str, message: str, retry_after: float | None = None) -> JSONResponse:
    headers = {} if retry_after is None else {"Retry-After": str(max(1, math.ceil(retry_after)))}
    return JSONResponse({"error": {"code": code, "message": message}}, status_code=status, headers=headers)


def validation_message(errors) -> str:
    return "; ".join(f"{'.'.join(str(p) for p in e['loc'])}: {e['msg']}" for e in errors[:10])


def is_malformed(errors) -> bool:
    """JSON that does not parse, or no body at all, is a 400; a body of the wrong shape is a 422."""
    return any(
        e["type"] == "json_invalid" or (e["type"] == "missing" and tuple(e["loc"]) == ("body",))
        for e in errors
    )


def allowed_methods(request: Request) -> str:
    """The methods of every route on this path, for a 405's Allow: starlette names only the first
    route it matched (GET /v1/maps/{map_id} hid DELETE)."""
    methods = set()
    for route in request.app.router.routes:
        if isinstance(route, APIRoute) and route.matches(request.scope)[0] != Match.NONE:
            methods |= route.methods
    return ", ".join(sorted(methods))


def _finite_float(text: str) -> float:
    value = float(text)
    if not math.isfinite(value):
        raise HTTPException(422, f"non-finite number {text} in the request")
    return value


def _no_constant(name: str):
    raise HTTPException(422, f"non-finite number {name} in the request")


class FiniteJsonRequest(Request):
    """Parses JSON refusing NaN/Infinity (Python's json accepts them), anywhere in the body, as a 422.

    FastAPI passes an HTTPException raised while reading the body through to the handlers.
    """

    async def json(self):
        if not hasattr(self, "_json"):
            self._json = json.loads(await self.body(), parse_constant=_no_constant, parse_float=_finite_float)
        return self._json


class FiniteJsonRoute(APIRoute):
    def get_route_handler(self):
        handler = super().get_route_handler()

        async def finite_json_handler(request: Request):
            return await handler(FiniteJsonRequest(request.scope, request.receive))

        return finite_json_handler


class BodyLimit:
    """ASGI middleware: refuse bodies over `max_bytes` (413) from Content-Length or while streaming."""

    def __init__(self, app, max_bytes: int):
        self.app = app
        self.max_bytes = max_bytes

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        length = dict(scope["headers"]).get(b"content-length")
        too_large = f"request body over {self.max_bytes} bytes"
        if length is not None and length.isdigit() and int(length) > self.max_bytes:
            return await error_response(413, "too_large", too_large)(scope, receive, send)
        received = 0

        async def limited_receive():
            nonlocal received
            message = await receive()
            received += len(message.get("body", b""))
            if received > self.max_bytes:
                raise HTTPException(413, too_large)  # FastAPI passes HTTPExceptions from body reading through
            return message

        return await self.app(scope, limited_receive, send)


class RequestMetrics:
    """ASGI middleware: count, time and log every request under its route template."""

    def __init__(self, app, metrics: Metrics):
        self.app = app
        self.metrics = metrics

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http":
            return await self.app(scope, receive, send)
        start = time.perf_counter()
        status = 500

        async def send_status(message):
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_status)
        finally:
            seconds = time.perf_counter() - start
            route = scope.get("route")
            endpoint = f"{scope['method']} {route.path}" if route is not None else "unmatched"
            self.metrics.observe("rest", endpoint, str(status), seconds)
            log.info(
                "request",
                extra={
                    "transport": "rest",
                    "method": scope["method"],
                    "path": scope["path"],
                    "status": status,
                    "ms": round(seconds * 1e3, 3),
                },
            )


def create_app(service: Service, metrics: Metrics, access: TokenCheck | None = None) -> FastAPI:
    """The REST app; with `access`, every route but the open ones (diffnav_server.auth) needs the token."""
    app = FastAPI(
        title="diffnav",
        version="1",
        description="Joint localization and planning with diffusion "
        "(wire contract v1: poses, ranges and paths in the map frame, meters and radians).",
        strict_content_type=False,  # a body without Content-Type is JSON too
    )
    app.router.route_class = FiniteJsonRoute

    @app.exception_handler(RequestValidationError)
    async def on_validation_error(request: Request, exc: RequestValidationError):
        errors = exc.errors()
        if is_malformed(errors):
            return error_response(
                400, "malformed_body", f"request body is not valid JSON: {validation_message(errors)}"
            )
        return error_response(422, "invalid", validation_message(errors))

    @app.exception_handler(HTTPException)
    async def on_http_error(request: Request, exc: HTTPException):
        response = error_response(exc.status_code, HTTP_CODES.get(exc.status_code, "error"), str(exc.detail))
        response.headers.update(exc.headers or {})
        if exc.status_code == 405:
            response.headers["Allow"] = allowed_methods(request)
        return response

    @app.exception_handler(EngineError)
    async def on_engine_error(request: Request, exc: EngineError):
        return error_response(exc.http_status, exc.code, exc.message, exc.retry_after)

    @app.exception_handler(Exception)
    async def on_crash(request: Request, exc: Exception):
        log.exception("unhandled error", extra={"path": request.url.path})
        return error_response(500, "internal", f"internal error: {type(exc).__name__}")

    retry_after = {"Retry-After": {"description": "seconds to wait", "schema": {"type": "integer"}}}
    errors = {s: {"model": schemas.ErrorBody} for s in (400, 401, 404, 413, 422)} | {
        s: {"model": schemas.ErrorBody, "headers": retry_after} for s in (429, 503)
    }

    stored = errors | {507: {"model": schemas.ErrorBody, "description": "the data directory is full"}}

    @app.post("/v1/maps", status_code=201, response_model=schemas.MapInfo, responses=stored)
    def put_map(body: Annotated[schemas.MapBody, Body()]):
        return service.put_map(body)

    @app.get("/v1/maps/{map_id}", response_model=schemas.MapInfo, responses=errors)
    def get_map(map_id: str):
        return service.get_map(map_id)

    @app.delete("/v1/maps/{map_id}", status_code=204, responses=errors)
    def delete_map(map_id: str):
        service.delete_map(map_id)
        return Response(status_code=204)

    @app.post("/v1/localize", response_model=schemas.LocalizeResponse, responses=errors)
    def localize(body: schemas.LocalizeRequest):
        return service.localize(body)

    @app.post("/v1/plan", response_model=schemas.PlanResponse, responses=errors)
    def plan(body: schemas.PlanRequest):
        return service.plan(body)

    @app.post("/v1/sessions", status_code=201, response_model=schemas.SessionResponse, responses=errors)
    def open_session(body: schemas.SessionRequest):
        return service.open_session(body)

    @app.post("/v1/sessions/{session_id}/replan", response_model=schemas.ReplanResponse, responses=errors)
    def replan(session_id: str, body: schemas.ReplanRequest):
        return service.replan(session_id, body)

    @app.delete("/v1/sessions/{session_id}", status_code=204, responses=errors)
    def close_session(session_id: str):
        service.close_session(session_id)
        return Response(status_code=204)

    @app.get("/v1/models", response_model=schemas.ModelList, responses=errors)
    def models():
        return service.models()

    @app.get("/v1/cluster", response_model=schemas.ClusterInfo, responses=errors)
    def cluster():
        return service.cluster()

    @app.get("/healthz")
    def healthz():
        return {"status": "ok"}

    @app.get("/readyz", responses={503: errors[503]})
    def readyz():
        if not service.ready:
            return error_response(503, "unavailable", "no model loaded yet", retry_after=1.0)
        return {"status": "ready"}

    @app.get("/metrics", response_class=PlainTextResponse, responses={401: {"model": schemas.ErrorBody}})
    def prometheus_metrics():
        return Response(generate_latest(metrics.registry), media_type=CONTENT_TYPE_LATEST)

    mount_console(app)
    app.add_middleware(BodyLimit, max_bytes=service.limits.max_body_bytes)
    if access is not None:  # ahead of reading the body, inside the metrics (401s are counted)
        app.add_middleware(BearerAuth, check=access)
    app.add_middleware(RequestMetrics, metrics=metrics)
    return app
