"""Domain errors and the one table that maps them to HTTP and gRPC status codes.

Every error names the request field it is about and, where there is one, the
limit it broke, so a robot integrator can fix the request without reading logs:
``points: 0 finite points after cropping to workspace [...]``, not "bad request".
"""

from __future__ import annotations

from dataclasses import dataclass

import grpc


class GraspdError(Exception):
    """Base class: ``field`` is the request field at fault ("" when none)."""

    def __init__(self, field: str, message: str) -> None:
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}" if field else message)

    @property
    def detail(self) -> str:
        return str(self)


class InvalidArgument(GraspdError):
    """The request is malformed or a value is outside its documented range."""


class ResourceExhausted(GraspdError):
    """The request is larger than a configured limit (points, bytes, grasps)."""


class NotReady(GraspdError):
    """The server is up but its models are not loaded yet."""


class Overloaded(GraspdError):
    """Too many plans in flight on this replica; retry later or elsewhere."""


class DeadlineExceeded(GraspdError):
    """The request's deadline (gRPC deadline, REST request timeout) passed before its plan was done."""


class Unauthenticated(GraspdError):
    """API keys are configured and the request carried none, or an unknown one."""


@dataclass(frozen=True)
class StatusMapping:
    http_status: int
    grpc_code: grpc.StatusCode


# The single place where domain errors become wire status codes; the FastAPI
# exception handler and the gRPC servicer both read it.
STATUS_BY_ERROR: dict[type[GraspdError], StatusMapping] = {
    InvalidArgument: StatusMapping(400, grpc.StatusCode.INVALID_ARGUMENT),
    ResourceExhausted: StatusMapping(413, grpc.StatusCode.RESOURCE_EXHAUSTED),
    NotReady: StatusMapping(503, grpc.StatusCode.UNAVAILABLE),
    Overloaded: StatusMapping(429, grpc.StatusCode.RESOURCE_EXHAUSTED),
    DeadlineExceeded: StatusMapping(504, grpc.StatusCode.DEADLINE_EXCEEDED),
    Unauthenticated: StatusMapping(401, grpc.StatusCode.UNAUTHENTICATED),
}


def status_for(error: GraspdError) -> StatusMapping:
    for cls in type(error).__mro__:
        if cls in STATUS_BY_ERROR:
            return STATUS_BY_ERROR[cls]  # type: ignore[index]
    return StatusMapping(500, grpc.StatusCode.INTERNAL)
