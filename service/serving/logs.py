"""Structured logs: one JSON object a line, with the request id of the request being served.

``configure(level, fmt)`` is called once by ``graspd serve``. The request id
lives in a context variable that the transports set per request (REST: the
``x-request-id`` header, or a new one; gRPC: the ``x-request-id`` metadata, or
a new one) and that travels into the worker thread a plan runs on, so every
log line a request causes carries it. Fields: ``ts`` (UTC, ISO 8601), ``level``,
``logger``, ``msg``, ``request_id`` (when there is one), any ``extra={...}``
fields, and ``exc_type`` / ``exc`` / ``traceback`` for logged exceptions (the
traceback stays in the log, never in a response).
"""

from __future__ import annotations

import contextvars
import json
import logging
import re
import sys
import uuid
from datetime import UTC, datetime

REQUEST_ID_HEADER = "x-request-id"  # HTTP header and gRPC metadata key
_VALID_ID = re.compile(r"^[A-Za-z0-9._:\-]{1,128}$")
request_id_var: contextvars.ContextVar[str | None] = contextvars.ContextVar("graspd_request_id", default=None)

# LogRecord attributes that are not "extra" fields.
_STANDARD = set(vars(logging.LogRecord("", 0, "", 0, "", None, None))) | {"message", "asctime", "taskName"}


def request_id_from(value: str | None) -> str:
    """The client's id when it is a sane token (<= 128 of ``[A-Za-z0-9._:-]``), else a new uuid4 hex."""
    if value and _VALID_ID.match(value):
        return value
    return uuid.uuid4().hex


class JsonFormatter(logging.Formatter):
    def format(self, record: logging.LogRecord) -> str:
        entry: dict[str, object] = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds").replace("+00:00", "Z"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        request_id = getattr(record, "request_id", None) or request_id_var.get()
        if request_id:
            entry["request_id"] = request_id
        for key, value in record.__dict__.items():
            if key not in _STANDARD and key not in entry and not key.startswith("_"):
                entry[key] = value if isinstance(value, (str, int, float, bool, type(None))) else str(value)
        if record.exc_info and record.exc_info[0] is not None:
            entry["exc_type"] = record.exc_info[0].__name__
            entry["exc"] = str(record.exc_info[1])
            entry["traceback"] = self.formatException(record.exc_info)
        return json.dumps(entry, ensure_ascii=False)


class TextFormatter(logging.Formatter):
    def __init__(self) -> None:
        super().__init__("%(asctime)s %(levelname)s %(name)s: %(message)s")

    def format(self, record: logging.LogRecord) -> str:
        line = super().format(record)
        request_id = getattr(record, "request_id", None) or request_id_var.get()
        return f"{line} [request_id={request_id}]" if request_id else line


def configure(level: str = "info", fmt: str = "json") -> None:
    """Route the root logger (and uvicorn's) to stderr with the chosen format."""
    handler = logging.StreamHandler(sys.stderr)
    handler.setFormatter(JsonFormatter() if fmt == "json" else TextFormatter())
    root = logging.getLogger()
    root.handlers[:] = [handler]
    root.setLevel(level.upper())
    logging.captureWarnings(True)  # numpy's RuntimeWarnings etc. become log records (logger "py.warnings")
    for name in ("uvicorn", "uvicorn.error", "uvicorn.access"):
        logger = logging.getLogger(name)
        logger.handlers[:] = []
        logger.propagate = True
