"""Engine errors: each carries the contract's error code, HTTP status and Retry-After.

The REST and gRPC layers map them to the contract's error body and status codes; the
engine never raises anything else for bad input.
"""


class EngineError(Exception):
    """Base of every error the engine reports to a client."""

    code = "internal"
    http_status = 500

    def __init__(self, message: str, retry_after: float | None = None):
        super().__init__(message)
        self.message = message
        self.retry_after = retry_after  # seconds a client should wait before retrying, or None


class NotFoundError(EngineError):
    """Unknown map, model or session (or an expired session)."""

    code = "not_found"
    http_status = 404


class InvalidError(EngineError):
    """Well-formed but invalid input: wrong shape, NaN/inf, out-of-range value, partial scan."""

    code = "invalid"
    http_status = 422


class TooLargeError(EngineError):
    """A map over the size limit (4096 cells a side)."""

    code = "too_large"
    http_status = 413


class OverloadedError(EngineError):
    """The denoiser queue or the session table is full (429), or no model is loaded (503)."""

    code = "overloaded"
    http_status = 429

    def __init__(self, message: str, retry_after: float = 1.0, http_status: int = 429):
        super().__init__(message, retry_after=retry_after)
        self.http_status = http_status
        if http_status == 503:
            self.code = "unavailable"


class StorageFullError(EngineError):
    """The data directory has no room for a posted map (the map is not stored, nothing is torn)."""

    code = "insufficient_storage"
    http_status = 507
