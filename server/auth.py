"""Bearer-token access (contract "Access"): one constant-time check behind both transports.

REST: an ASGI middleware in front of every route except /healthz and /readyz, and except the web
console's static pages under /console: a browser navigating to a page cannot send a header, so the
pages load freely and every API call they make carries the token like any other client's.
gRPC: a server interceptor in front of every method except grpc.health.v1.Health (reflection needs
the token too). A missing or wrong token is 401 / UNAUTHENTICATED with the contract's error body.
"""

import hmac
import ipaddress
import logging
from pathlib import Path

import grpc
from starlette.responses import JSONResponse

log = logging.getLogger("diffnav.server")

OPEN_PATHS = frozenset({"/healthz", "/readyz"})
OPEN_PREFIX = "/console"  # the console's static files (its API calls need the token)
OPEN_GRPC_SERVICE = "/grpc.health.v1.Health/"
CODE = "unauthorized"
MESSAGE = "missing or wrong token: send 'Authorization: Bearer <token>'"


def read_token(path: Path) -> str:
    """The token in `path`, without surrounding whitespace (a trailing newline is common)."""
    token = Path(path).read_text().strip()
    if not token or any(c.isspace() for c in token):
        raise ValueError(f"{path} must hold one token, without spaces")
    return token


def is_loopback(host: str) -> bool:
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def warn_if_open(host: str, token: str | None) -> None:
    """A server reachable from other hosts without a token lets anyone in: say so."""
    if token is None and not is_loopback(host):
        log.warning(
            "serving on a non-loopback address without --auth-token-file: anyone who reaches it can use it",
            extra={"host": host},
        )


class TokenCheck:
    """Whether a request's credentials carry the server's token (hmac.compare_digest: constant time)."""

    def __init__(self, token: str):
        self._token = token.encode()

    def accepts(self, authorization: str | bytes | None, scheme_optional: bool = False) -> bool:
        if authorization is None:
            return False
        value = (
            authorization.encode("latin-1", "replace") if isinstance(authorization, str) else authorization
        )
        scheme, _, credentials = value.strip().partition(b" ")
        if scheme.lower() != b"bearer":
            if not scheme_optional:
                return False
            credentials = value  # gRPC clients may send the bare token
        return hmac.compare_digest(credentials.strip(), self._token)


def unauthorized() -> JSONResponse:
    return JSONResponse(
        {"error": {"code": CODE, "message": MESSAGE}}, status_code=401, headers={"WWW-Authenticate": "Bearer"}
    )


class BearerAuth:
    """ASGI middleware: 401 for a REST request without the token, outside the open paths."""

    def __init__(self, app, check: TokenCheck):
        self.app = app
        self.check = check

    async def __call__(self, scope, receive, send):
        if scope["type"] != "http" or self._open(scope["path"]):
            return await self.app(scope, receive, send)
        authorization = dict(scope["headers"]).get(b"authorization")
        if not self.check.accepts(authorization):
            return await unauthorized()(scope, receive, send)
        return await self.app(scope, receive, send)

    @staticmethod
    def _open(path: str) -> bool:
        return path in OPEN_PATHS or path == OPEN_PREFIX or path.startswith(OPEN_PREFIX + "/")


def _refuse(request, context: grpc.ServicerContext):
    context.set_trailing_metadata((("diffnav-error-code", CODE),))
    context.abort(grpc.StatusCode.UNAUTHENTICATED, MESSAGE)


class TokenInterceptor(grpc.ServerInterceptor):
    """gRPC: UNAUTHENTICATED for a call without the token in its `authorization` metadata."""

    def __init__(self, check: TokenCheck):
        self.check = check

    def intercept_service(self, continuation, handler_call_details):
        handler = continuation(handler_call_details)
        if handler is None or handler_call_details.method.startswith(OPEN_GRPC_SERVICE):
            return handler
        metadata = dict(handler_call_details.invocation_metadata or ())
        if self.check.accepts(metadata.get("authorization"), scheme_optional=True):
            return handler
        # the refusal must have the method's own arity (unary or streaming on each side)
        make = {
            (False, False): grpc.unary_unary_rpc_method_handler,
            (False, True): grpc.unary_stream_rpc_method_handler,
            (True, False): grpc.stream_unary_rpc_method_handler,
            (True, True): grpc.stream_stream_rpc_method_handler,
        }[(handler.request_streaming, handler.response_streaming)]
        return make(_refuse, handler.request_deserializer, handler.response_serializer)
