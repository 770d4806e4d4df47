"""The two transports' plumbing, shared by the blocking and the asyncio client: gRPC channels
(TLS, token metadata, message limits) and health check, httpx options, the REST routes and
their error answers, and the unary RPCs per operation.
"""

import ssl
from pathlib import Path

import grpc
import httpx

from diffnav_client import grpc_codec as codec
from diffnav_client.errors import DiffnavError
from diffnav_client.proto import diffnav_pb2 as pb
from diffnav_client.proto import diffnav_pb2_grpc as pb_grpc

HEALTH_CHECK = "/grpc.health.v1.Health/Check"
SERVING = b"\x08\x01"  # grpc.health.v1.HealthCheckResponse{status: SERVING}, encoded


GRPC_OPTIONS = [  # both clients: 256 MiB messages each way (gRPC receives at most 4 MiB by default)
    ("grpc.max_receive_message_length", 256 << 20),
    ("grpc.max_send_message_length", 256 << 20),
]


class Connection:
    """What both clients open: a gRPC channel and stub, or an httpx client. Subclasses name the
    gRPC API (grpc or grpc.aio) and the httpx class (Client or AsyncClient) they open them with."""

    grpc_api = grpc
    http_class = httpx.Client

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        transport: str = "rest",
        timeout: float = 30.0,
        token: str | None = None,
        ca_file: str | Path | None = None,
    ):
        self.transport = check_transport(transport)
        self.timeout = timeout
        self._metadata = grpc_metadata(token)
        if transport == "grpc":
            self._channel = grpc_channel(self.grpc_api, base_url, ca_file)
            self._stub = pb_grpc.NavigationStub(self._channel)
        else:
            self._http = self.http_class(**http_options(base_url, timeout, token, ca_file))


def check_transport(transport: str) -> str:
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


def rest_request(op: str, key: str | None, body: dict | None) -> tuple[str, str, dict | None]:
    method, path = REST_ROUTES[op]
    return method, path.format(key), body


def rest_answer(response: httpx.Response):
    if response.status_code >= 400:
        raise rest_error(response)
    return None if response.status_code == 204 else response.json()


class GrpcCalls:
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
