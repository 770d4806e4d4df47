"""`DiffnavClient` (blocking) and `AsyncDiffnavClient`: one interface over REST and gRPC.

Both build the REST body (a dict) for a call; the REST transport posts it, the gRPC transport
encodes it as the matching message (`grpc_codec`), and the answer comes back as the same typed
result. Errors of either transport raise `DiffnavError`.

The blocking client is here; the asyncio one is diffnav_client.async_client's, the request
bodies diffnav_client.request_bodies' and the transports' plumbing diffnav_client.transport's.
Everything the package exported from this module is still importable from it.
"""

import queue
from collections.abc import Iterable, Iterator

import grpc
import httpx

from diffnav_client import grpc_codec as codec
from diffnav_client.async_client import AsyncDiffnavClient, AsyncReplanSession
from diffnav_client.errors import DiffnavError
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.request_bodies import localize_body, map_body, plan_body, replan_body
from diffnav_client.transport import (
    HEALTH_CHECK,
    SERVING,
    Connection,
    GrpcCalls,
    rest_answer,
    rest_request,
)
from diffnav_client.types import LocalizeResult, MapInfo, ModelInfo, Odometry, PlanResult, ReplanResult

__all__ = [
    "AsyncDiffnavClient",
    "AsyncReplanSession",
    "DiffnavClient",
    "ReplanSession",
    "localize_body",
    "map_body",
    "plan_body",
    "replan_body",
]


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


class DiffnavClient(Connection):
    """Blocking client. `transport="rest"` takes an http(s) base URL, `"grpc"` a host:port
    (grpcs://host:port for TLS). `token`: the server's --auth-token-file token; `ca_file`: a PEM CA
    bundle to trust (TLS; over gRPC it also turns TLS on)."""

    def _rest(self, op: str, key: str | None, body: dict | None):
        method, path, body = rest_request(op, key, body)
        return rest_answer(self._http.request(method, path, json=body))

    def _call(self, op: str, key: str | None = None, body: dict | None = None):
        if self.transport == "rest":
            return self._rest(op, key, body)
        name, request, decode = GrpcCalls.encode(op, key, body)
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
