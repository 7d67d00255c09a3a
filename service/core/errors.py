"""Domain errors: what went wrong with a request, and which field it was.

Every error names the request field it is about and, where there is one, the
limit it broke, so a robot integrator can fix the request without reading logs:
``points: 0 finite points after cropping to workspace [...]``, not "bad request".
The transports map each class to an HTTP status and a gRPC code in one table,
``service.serving.status``; nothing here knows about either.
"""

from __future__ import annotations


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


class ShuttingDown(GraspdError):
    """The server is stopping and its shutdown grace ran out before the plan was done;
    retry on another replica (a plan has no side effects)."""


class DeadlineExceeded(GraspdError):
    """The request's deadline (gRPC deadline, REST request timeout) passed before its plan was done."""


class Unauthenticated(GraspdError):
    """API keys are configured and the request carried none, or an unknown one."""
