"""`DiffnavClient` (blocking) and `AsyncDiffnavClient`: one interface over REST and gRPC.

Both build the REST body (a dict) for a call; the REST transport posts it, the gRPC transport
encodes it as the matching message (`grpc_codec`), and the answer comes back as the same typed
result. Errors of either transport raise `DiffnavError`.
"""

import queue
import ssl
from collections.abc import Iterable, Iterator
from pathlib import Path

import grpc
import httpx

from diffnav_client import grpc_codec as codec
from diffnav_client.errors import DiffnavError
from diffnav_client.maps import load_ros_map
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc
from diffnav_client.types import (
    LocalizeResult,
    MapInfo,
    ModelInfo,
    Odometry,
    PlanResult,
    ReplanResult,
    pose_dict,
    scan_dict,
)

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
SERVING = b"\x08\x01"  # grpc.health.v1.HealthCheckResponse{status: SERVING}, encoded


# --- request bodies (the REST form; gRPC encodes the same dicts) ------------------------------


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


GRPC_OPTIONS = [  # both clients: 256 MiB messages each way (gRPC receives at most 4 MiB by default)
    ("grpc.max_receive_message_length", 256 << 20),
    ("grpc.max_send_message_length", 256 << 20),
]


def _check_transport(transport: str) -> str:
    if transport not in ("rest", "grpc"):
        raise ValueError(f"transport must be 'rest' or 'grpc', not {transport!r}")
    return transport


def grpc_target(base_url: str) -> str:
    for scheme in ("grpc://", "grpcs://", "http://", "https://"):
        base_url = base_url.removeprefix(scheme)
    return base_url.rstrip("/")


def grpc_channel(module, base_url: str, ca_file: str | Path | None):
    """A `module.*_channel` (grpc or grpc.aio): TLS for grpcs:// or with a CA file (trusting it,
    else the system's roots), plain otherwise."""
    target = grpc_target(base_url)
    if ca_file is None and not base_url.startswith("grpcs://"):
        return module.insecure_channel(target, options=GRPC_OPTIONS)
    roots = None if ca_file is None else Path(ca_file).read_bytes()
    return module.secure_channel(target, grpc.ssl_channel_credentials(roots), options=GRPC_OPTIONS)


def grpc_metadata(token: str | None) -> tuple | None:
    return None if token is None else (("authorization", f"Bearer {token}"),)


def http_options(base_url: str, timeout: float, token: str | None, ca_file: str | Path | None) -> dict:
    """httpx client arguments: the Bearer token on every request, TLS trusting `ca_file` if given."""
    headers = {} if token is None else {"Authorization": f"Bearer {token}"}
    verify = True if ca_file is None else ssl.create_default_context(cafile=str(ca_file))
    return {"base_url": base_url, "timeout": timeout, "headers": headers, "verify": verify}


def rest_error(response: httpx.Response) -> DiffnavError:
    try:
        error = response.json()["error"]
        code, message = error["code"], error["message"]
    except (ValueError, KeyError, TypeError):
        code, message = "http_error", response.text[:200]
    retry_after = response.headers.get("Retry-After")
    return DiffnavError(
        response.status_code, code, message, None if retry_after is None else float(retry_after)
    )


REST_ROUTES = {
    "put_map": ("POST", "/v1/maps"),
    "get_map": ("GET", "/v1/maps/{}"),
    "delete_map": ("DELETE", "/v1/maps/{}"),
    "models": ("GET", "/v1/models"),
    "localize": ("POST", "/v1/localize"),
    "plan": ("POST", "/v1/plan"),
    "open_session": ("POST", "/v1/sessions"),
    "replan": ("POST", "/v1/sessions/{}/replan"),
    "close_session": ("DELETE", "/v1/sessions/{}"),
}


def _rest_request(op: str, key: str | None, body: dict | None) -> tuple[str, str, dict | None]:
    method, path = REST_ROUTES[op]
    return method, path.format(key), body


def _rest_answer(response: httpx.Response):
    if response.status_code >= 400:
        raise rest_error(response)
    return None if response.status_code == 204 else response.json()


class _GrpcCalls:
    """The unary RPCs as (stub method name, request encoder, response decoder) per operation."""

    ops = {
        "put_map": ("PutMap", codec.map_msg, codec.map_info_dict),
        "get_map": ("GetMap", lambda k: pb.MapId(map_id=k), codec.map_info_dict),
        "delete_map": ("DeleteMap", lambda k: pb.MapId(map_id=k), lambda m: None),
        "models": ("ListModels", lambda _: pb.Empty(), codec.models_dict),
        "localize": ("Localize", codec.localize_msg, codec.localize_dict),
        "plan": ("Plan", codec.plan_msg, codec.plan_dict),
    }

    @classmethod
    def encode(cls, op: str, key: str | None, body: dict | None):
        name, encode, decode = cls.ops[op]
        return name, encode(key if body is None else body), decode


# --- blocking ---------------------------------------------------------------------------------


class ReplanSession:
    """A replanning session: `initial` is the opening plan; `replan()` answers each new scan in order.

    Over gRPC it is one bidirectional `Replan` stream; over REST the /v1/sessions routes. Closing
    (or leaving the `with` block) ends the stream / deletes the session.
    """

    def __init__(self, client: "DiffnavClient", body: dict):
        self._client = client
        self._closed = False
        if client.transport == "grpc":
            self._requests: queue.Queue = queue.Queue()
            self._requests.put(pb.ReplanRequest(open=codec.plan_msg(body)))
            self._responses = client._stub.Replan(
                iter(self._requests.get, None), timeout=None, metadata=client._metadata
            )
            answer = self._next()
        else:
            answer = client._rest("open_session", None, body)
        self.initial = PlanResult.from_dict(answer)
        self.session_id: str = answer["session_id"]

    def _next(self) -> dict:
        try:
            return codec.replan_dict(next(self._responses))
        except grpc.RpcError as e:
            self._closed = True
            raise codec.rpc_error(e) from None

    def replan(self, scan, odometry: Odometry | dict | None = None) -> ReplanResult:
        if self._closed:
            raise DiffnavError(404, "not_found", "the session is closed")
        body = replan_body(scan, odometry)
        if self._client.transport == "grpc":
            self._requests.put(codec.step_msg(body))
            return ReplanResult.from_dict(self._next())
        return ReplanResult.from_dict(self._client._rest("replan", self.session_id, body))

    def stream(self, steps: Iterable) -> Iterator[ReplanResult]:
        """Replan for each (scan, odometry) in `steps`, yielding the answers in order."""
        for scan, odometry in steps:
            yield self.replan(scan, odometry)

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._client.transport == "grpc":
            self._requests.put(None)  # half-close: the server ends the stream and closes the session
            for _ in self._responses:
                pass
        else:
            try:
                self._client._rest("close_session", self.session_id, None)
            except DiffnavError as e:
                if e.status != 404:  # an expired session is already closed
                    raise

    def __enter__(self) -> "ReplanSession":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class DiffnavClient:
    """Blocking client. `transport="rest"` takes an http(s) base URL, `"grpc"` a host:port
    (grpcs://host:port for TLS). `token`: the server's --auth-token-file token; `ca_file`: a PEM CA
    bundle to trust (TLS; over gRPC it also turns TLS on)."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        transport: str = "rest",
        timeout: float = 30.0,
        token: str | None = None,
        ca_file: str | Path | None = None,
    ):
        self.transport = _check_transport(transport)
        self.timeout = timeout
        self._metadata = grpc_metadata(token)
        if transport == "grpc":
            self._channel = grpc_channel(grpc, base_url, ca_file)
            self._stub = pb_grpc.NavigationStub(self._channel)
        else:
            self._http = httpx.Client(**http_options(base_url, timeout, token, ca_file))

    def _rest(self, op: str, key: str | None, body: dict | None):
        method, path, body = _rest_request(op, key, body)
        return _rest_answer(self._http.request(method, path, json=body))

    def _call(self, op: str, key: str | None = None, body: dict | None = None):
        if self.transport == "rest":
            return self._rest(op, key, body)
        name, request, decode = _GrpcCalls.encode(op, key, body)
        try:
            return decode(getattr(self._stub, name)(request, timeout=self.timeout, metadata=self._metadata))
        except grpc.RpcError as e:
            raise codec.rpc_error(e) from None

    def put_map(self, map_) -> MapInfo:
        """Store a map (either wire form as a dict, or a ROS map YAML path); the id is its content hash."""
        return MapInfo.from_dict(self._call("put_map", body=map_body(map_)))

    def get_map(self, map_id: str) -> MapInfo:
        return MapInfo.from_dict(self._call("get_map", map_id))

    def delete_map(self, map_id: str) -> None:
        self._call("delete_map", map_id)

    def models(self) -> list[ModelInfo]:
        return [ModelInfo.from_dict(m) for m in self._call("models")["models"]]

    def localize(self, map_, scan, **options) -> LocalizeResult:
        """`map_`: a map id, a map dict or a ROS map YAML path; options as in the contract."""
        return LocalizeResult.from_dict(self._call("localize", body=localize_body(map_, scan, **options)))

    def plan(self, map_, scan, goal, **options) -> PlanResult:
        return PlanResult.from_dict(self._call("plan", body=plan_body(map_, scan, goal, **options)))

    def replan_session(self, map_, goal, scan, **options) -> ReplanSession:
        return ReplanSession(self, plan_body(map_, scan, goal, **options))

    def ready(self) -> bool:
        """REST /readyz, or the gRPC health service, says a model is loaded."""
        try:
            if self.transport == "rest":
                return self._http.get("/readyz").status_code == 200
            check = self._channel.unary_unary(HEALTH_CHECK)
            return check(b"", timeout=self.timeout) == SERVING
        except (httpx.TransportError, grpc.RpcError):
            return False

    def close(self) -> None:
        (self._channel if self.transport == "grpc" else self._http).close()

    def __enter__(self) -> "DiffnavClient":
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# --- asyncio ----------------------------------------------------------------------------------


class AsyncReplanSession:
    """The asyncio `ReplanSession`: `await session.replan(scan)`; `async with` closes it."""

    def __init__(self, client: "AsyncDiffnavClient", body: dict):
        self._client = client
        self._body = body
        self._closed = False
        self._opened = False
        self._stream = None

    async def open(self) -> "AsyncReplanSession":
        if self._client.transport == "grpc":
            self._stream = self._client._stub.Replan(metadata=self._client._metadata)
            await self._stream.write(pb.ReplanRequest(open=codec.plan_msg(self._body)))
            answer = await self._read()
        else:
            answer = await self._client._rest("open_session", None, self._body)
        self.initial = PlanResult.from_dict(answer)
        self.session_id: str = answer["session_id"]
        self._opened = True
        return self

    async def _read(self) -> dict:
        try:
            message = await self._stream.read()
        except grpc.RpcError as e:
            self._closed = True
            raise codec.rpc_error(e) from None
        if message is grpc.aio.EOF:
            self._closed = True
            raise DiffnavError(503, "unavailable", "the server ended the Replan stream")
        return codec.replan_dict(message)

    async def replan(self, scan, odometry: Odometry | dict | None = None) -> ReplanResult:
        if self._closed:
            raise DiffnavError(404, "not_found", "the session is closed")
        body = replan_body(scan, odometry)
        if self._client.transport == "grpc":
            try:
                await self._stream.write(codec.step_msg(body))
            except grpc.RpcError as e:
                self._closed = True
                raise codec.rpc_error(e) from None
            return ReplanResult.from_dict(await self._read())
        return ReplanResult.from_dict(await self._client._rest("replan", self.session_id, body))

    async def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        if self._client.transport == "grpc":
            await self._stream.done_writing()
            while (
                await self._stream.read() is not grpc.aio.EOF
            ):  # the server ends the stream, closing the session
                pass
        else:
            try:
                await self._client._rest("close_session", self.session_id, None)
            except DiffnavError as e:
                if e.status != 404:
                    raise

    async def __aenter__(self) -> "AsyncReplanSession":
        return self if self._opened else await self.open()

    async def __aexit__(self, *exc) -> None:
        await self.close()


class AsyncDiffnavClient:
    """The asyncio client: the same methods (and token, ca_file) as `DiffnavClient`, awaited."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        transport: str = "rest",
        timeout: float = 30.0,
        token: str | None = None,
        ca_file: str | Path | None = None,
    ):
        self.transport = _check_transport(transport)
        self.timeout = timeout
        self._metadata = grpc_metadata(token)
        if transport == "grpc":
            self._channel = grpc_channel(grpc.aio, base_url, ca_file)
            self._stub = pb_grpc.NavigationStub(self._channel)
        else:
            self._http = httpx.AsyncClient(**http_options(base_url, timeout, token, ca_file))

    async def _rest(self, op: str, key: str | None, body: dict | None):
        method, path, body = _rest_request(op, key, body)
        return _rest_answer(await self._http.request(method, path, json=body))

    async def _call(self, op: str, key: str | None = None, body: dict | None = None):
        if self.transport == "rest":
            return await self._rest(op, key, body)
        name, request, decode = _GrpcCalls.encode(op, key, body)
        try:
            call = getattr(self._stub, name)
            return decode(await call(request, timeout=self.timeout, metadata=self._metadata))
        except grpc.RpcError as e:
            raise codec.rpc_error(e) from None

    async def put_map(self, map_) -> MapInfo:
        return MapInfo.from_dict(await self._call("put_map", body=map_body(map_)))

    async def get_map(self, map_id: str) -> MapInfo:
        return MapInfo.from_dict(await self._call("get_map", map_id))

    async def delete_map(self, map_id: str) -> None:
        await self._call("delete_map", map_id)

    async def models(self) -> list[ModelInfo]:
        return [ModelInfo.from_dict(m) for m in (await self._call("models"))["models"]]

    async def localize(self, map_, scan, **options) -> LocalizeResult:
        return LocalizeResult.from_dict(
            await self._call("localize", body=localize_body(map_, scan, **options))
        )

    async def plan(self, map_, scan, goal, **options) -> PlanResult:
        return PlanResult.from_dict(await self._call("plan", body=plan_body(map_, scan, goal, **options)))

    def replan_session(self, map_, goal, scan, **options) -> AsyncReplanSession:
        """`async with client.replan_session(...) as session:` (or `await ....open()`)."""
        return AsyncReplanSession(self, plan_body(map_, scan, goal, **options))

    async def ready(self) -> bool:
        try:
            if self.transport == "rest":
                return (await self._http.get("/readyz")).status_code == 200
            return await self._channel.unary_unary(HEALTH_CHECK)(b"", timeout=self.timeout) == SERVING
        except (httpx.TransportError, grpc.RpcError):
            return False

    async def close(self) -> None:
        await (self._channel.close() if self.transport == "grpc" else self._http.aclose())

    async def __aenter__(self) -> "AsyncDiffnavClient":
        return self

    async def __aexit__(self, *exc) -> None:
        await self.close()
