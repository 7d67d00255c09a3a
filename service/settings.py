"""Server settings: one frozen object, built in ``main()`` from flags and env vars.

Nothing here runs at import time. Precedence: command-line flag, then the
``GRASPD_*`` environment variable, then the default below:

====================  ==========================  ==========
setting               environment variable        default
====================  ==========================  ==========
host                  GRASPD_HOST                 0.0.0.0
http_port             GRASPD_HTTP_PORT            8000
grpc_port             GRASPD_GRPC_PORT            50051
max_points            GRASPD_MAX_POINTS           2000000
max_body_bytes        GRASPD_MAX_BODY_BYTES       67108864 (64 MiB)
max_list_points       GRASPD_MAX_LIST_POINTS      10000
grpc_workers          GRASPD_GRPC_WORKERS         4
log_level             GRASPD_LOG_LEVEL            info
====================  ==========================  ==========

``max_body_bytes`` caps an HTTP request body and is also the gRPC maximum
receive message size. ``max_list_points`` caps the JSON nested-list form of
``cloud.points`` (it is for hand-written requests; send base64 or binary for
anything bigger).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from typing import Mapping

from service.params import Limits

ENV_PREFIX = "GRASPD_"


@dataclass(frozen=True)
class Settings:
    host: str = "0.0.0.0"
    http_port: int = 8000
    grpc_port: int = 50051
    limits: Limits = field(default_factory=Limits)
    max_list_points: int = 10_000
    grpc_workers: int = 4
    log_level: str = "info"

    @property
    def grpc_max_message_bytes(self) -> int:
        return self.limits.max_body_bytes

    def __post_init__(self) -> None:
        for name in ("http_port", "grpc_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise ValueError(f"{name} must be in [0, 65535], got {port}")
        for name, value in (
            ("max_points", self.limits.max_points),
            ("max_body_bytes", self.limits.max_body_bytes),
            ("max_list_points", self.max_list_points),
            ("grpc_workers", self.grpc_workers),
        ):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``graspd serve`` flags; each defaults to its env var, then to ``Settings``."""
    parser.add_argument("--host", help="interface to bind both transports to [GRASPD_HOST, 0.0.0.0]")
    parser.add_argument("--http-port", type=int, help="REST port [GRASPD_HTTP_PORT, 8000]")
    parser.add_argument("--grpc-port", type=int, help="gRPC port [GRASPD_GRPC_PORT, 50051]")
    parser.add_argument("--max-points", type=int, help="most points per cloud [GRASPD_MAX_POINTS, 2000000]")
    parser.add_argument("--max-body-bytes", type=int, help="largest HTTP body / gRPC message, bytes [GRASPD_MAX_BODY_BYTES, 64 MiB]")
    parser.add_argument("--max-list-points", type=int, help="most points as JSON nested lists [GRASPD_MAX_LIST_POINTS, 10000]")
    parser.add_argument("--grpc-workers", type=int, help="gRPC worker threads [GRASPD_GRPC_WORKERS, 4]")
    parser.add_argument("--log-level", help="debug|info|warning|error [GRASPD_LOG_LEVEL, info]")


def settings_from(args: argparse.Namespace | None = None, environ: Mapping[str, str] | None = None) -> Settings:
    """Build ``Settings`` from parsed flags (None = unset) over ``GRASPD_*`` env vars."""
    environ = os.environ if environ is None else environ
    defaults = Settings()

    def pick(name: str, cast: type, default):
        flag = getattr(args, name, None) if args is not None else None
        if flag is not None:
            return cast(flag)
        env = environ.get(ENV_PREFIX + name.upper())
        if env is not None and env != "":
            try:
                return cast(env)
            except ValueError:
                raise ValueError(f"{ENV_PREFIX}{name.upper()}: cannot read {env!r} as {cast.__name__}") from None
        return default

    return Settings(
        host=pick("host", str, defaults.host),
        http_port=pick("http_port", int, defaults.http_port),
        grpc_port=pick("grpc_port", int, defaults.grpc_port),
        limits=Limits(
            max_points=pick("max_points", int, defaults.limits.max_points),
            max_body_bytes=pick("max_body_bytes", int, defaults.limits.max_body_bytes),
        ),
        max_list_points=pick("max_list_points", int, defaults.max_list_points),
        grpc_workers=pick("grpc_workers", int, defaults.grpc_workers),
        log_level=pick("log_level", str, defaults.log_level).lower(),
    )
