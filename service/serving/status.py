"""The one table that maps domain errors to HTTP statuses and gRPC codes.

The FastAPI exception handler and the gRPC servicer both read it, so an error
answers the same on both transports.
"""

from __future__ import annotations

from dataclasses import dataclass

import grpc

from service.core.errors import (
    DeadlineExceeded,
    GraspdError,
    InvalidArgument,
    NotReady,
    Overloaded,
    ResourceExhausted,
    ShuttingDown,
    Unauthenticated,
)


@dataclass(frozen=True)
class StatusMapping:
    http_status: int
    grpc_code: grpc.StatusCode


STATUS_BY_ERROR: dict[type[GraspdError], StatusMapping] = {
    InvalidArgument: StatusMapping(400, grpc.StatusCode.INVALID_ARGUMENT),
    ResourceExhausted: StatusMapping(413, grpc.StatusCode.RESOURCE_EXHAUSTED),
    NotReady: StatusMapping(503, grpc.StatusCode.UNAVAILABLE),
    ShuttingDown: StatusMapping(503, grpc.StatusCode.UNAVAILABLE),
    Overloaded: StatusMapping(429, grpc.StatusCode.RESOURCE_EXHAUSTED),
    DeadlineExceeded: StatusMapping(504, grpc.StatusCode.DEADLINE_EXCEEDED),
    Unauthenticated: StatusMapping(401, grpc.StatusCode.UNAUTHENTICATED),
}


def status_for(error: GraspdError) -> StatusMapping:
    for cls in type(error).__mro__:
        if cls in STATUS_BY_ERROR:
            return STATUS_BY_ERROR[cls]
    return StatusMapping(500, grpc.StatusCode.INTERNAL)


def status_name(error: BaseException) -> str:
    """The gRPC-style status name of an error (``INTERNAL`` for anything not a ``GraspdError``)."""
    if isinstance(error, GraspdError):
        return status_for(error).grpc_code.name
    return "INTERNAL"
