"""The one exception the SDK raises for an API error, over either transport."""


class DiffnavError(Exception):
    """An error answer: the contract's `code`, the HTTP `status` (gRPC codes mapped to it) and Retry-After."""

    def __init__(
        self,
        status: int,
        code: str,
        message: str,
        retry_after: float | None = None,
        grpc_status: str | None = None,
    ):
        super().__init__(f"{status} {code}: {message}")
        self.status = status  # HTTP status (REST), or the one matching the gRPC status code
        self.code = code  # the contract's error code, e.g. "not_found", "invalid", "overloaded"
        self.message = message
        self.retry_after = retry_after  # seconds to wait before retrying, when the server said so
        self.grpc_status = grpc_status  # e.g. "NOT_FOUND" over gRPC, None over REST
