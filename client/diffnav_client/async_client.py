"""`AsyncDiffnavClient` and its `AsyncReplanSession`: the asyncio twins of diffnav_client.client's
blocking client, the same methods awaited, over the same bodies and transports.
"""

import grpc
import httpx

from diffnav_client import grpc_codec as codec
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


class AsyncDiffnavClient(Connection):
    """The asyncio client: the same methods (and token, ca_file) as `DiffnavClient`, awaited."""

    grpc_api = grpc.aio
    http_class = httpx.AsyncClient

    async def _rest(self, op: str, key: str | None, body: dict | None):
        method, path, body = rest_request(op, key, body)
        return rest_answer(await self._http.request(method, path, json=body))

    async def _call(self, op: str, key: str | None = None, body: dict | None = None):
        if self.transport == "rest":
            return await self._rest(op, key, body)
        name, request, decode = GrpcCalls.encode(op, key, body)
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
