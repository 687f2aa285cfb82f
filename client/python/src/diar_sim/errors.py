"""The exceptions of :mod:`diar_sim.client`: one :class:`DiarError` subclass per gRPC status code."""

from __future__ import annotations

import re

import grpc


class DiarError(Exception):
    """A failed call. ``code`` is the ``grpc.StatusCode`` (``None`` for client-side errors)."""

    code: grpc.StatusCode | None = None

    def __init__(self, details: str, code: grpc.StatusCode | None = None, method: str = ""):
        self.details = details
        if code is not None:
            self.code = code
        self.method = method
        where = f"{method}: " if method else ""
        name = self.code.name if self.code is not None else "CLIENT_ERROR"
        super().__init__(f"{where}{name}: {details}")


class InvalidArgument(DiarError, ValueError):
    """INVALID_ARGUMENT. ``field`` is the offending field named by the server, or ``None``."""

    code = grpc.StatusCode.INVALID_ARGUMENT
    _FIELD = re.compile(r"^([A-Za-z_][\w.\[\]]*):\s")

    def __init__(self, details: str, code=None, method: str = ""):
        super().__init__(details, code, method)
        m = self._FIELD.match(details or "")
        self.field = m.group(1) if m else None


class NotFound(DiarError, LookupError):
    """NOT_FOUND: unknown model, or unknown / ended / expired episode."""

    code = grpc.StatusCode.NOT_FOUND


class AlreadyExists(DiarError):
    code = grpc.StatusCode.ALREADY_EXISTS


class ResourceExhausted(DiarError):
    """RESOURCE_EXHAUSTED: too many episodes, or the inference queue is full."""

    code = grpc.StatusCode.RESOURCE_EXHAUSTED


class DeadlineExceeded(DiarError, TimeoutError):
    """DEADLINE_EXCEEDED: the deadline passed before the answer came."""

    code = grpc.StatusCode.DEADLINE_EXCEEDED


class Unavailable(DiarError, ConnectionError):
    """UNAVAILABLE: no connection, or the server is loading or shutting down."""

    code = grpc.StatusCode.UNAVAILABLE


class Unauthenticated(DiarError, PermissionError):
    """UNAUTHENTICATED: a bearer token is required and was missing or wrong."""

    code = grpc.StatusCode.UNAUTHENTICATED


class PermissionDenied(DiarError, PermissionError):
    code = grpc.StatusCode.PERMISSION_DENIED


class FailedPrecondition(DiarError):
    """FAILED_PRECONDITION: e.g. an ActRequest.step that is neither the next step nor a retry."""

    code = grpc.StatusCode.FAILED_PRECONDITION


class Aborted(DiarError):
    code = grpc.StatusCode.ABORTED


class OutOfRange(DiarError):
    code = grpc.StatusCode.OUT_OF_RANGE


class Cancelled(DiarError):
    code = grpc.StatusCode.CANCELLED


class Unimplemented(DiarError):
    code = grpc.StatusCode.UNIMPLEMENTED


class Internal(DiarError):
    """INTERNAL, UNKNOWN or DATA_LOSS: a server-side failure."""

    code = grpc.StatusCode.INTERNAL


_BY_CODE: dict[grpc.StatusCode, type[DiarError]] = {
    c.code: c
    for c in (
        InvalidArgument, NotFound, AlreadyExists, ResourceExhausted, DeadlineExceeded, Unavailable,
        Unauthenticated, PermissionDenied, FailedPrecondition, Aborted, OutOfRange, Cancelled,
        Unimplemented, Internal,
    )
}
_BY_CODE[grpc.StatusCode.UNKNOWN] = Internal
_BY_CODE[grpc.StatusCode.DATA_LOSS] = Internal


def error_from_rpc(err: grpc.RpcError, method: str = "") -> DiarError:
    """The :class:`DiarError` for a ``grpc.RpcError``."""
    code = err.code() if hasattr(err, "code") else grpc.StatusCode.UNKNOWN
    details = (err.details() if hasattr(err, "details") else None) or str(err)
    cls = _BY_CODE.get(code, DiarError)
    return cls(details, code, method)
