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
grpc_workers          GRASPD_GRPC_WORKERS         max_in_flight + 4
log_level             GRASPD_LOG_LEVEL            info
log_format            GRASPD_LOG_FORMAT           json (or text)
max_in_flight         GRASPD_MAX_IN_FLIGHT        number of CPU cores
retry_after_s         GRASPD_RETRY_AFTER_S        1
request_timeout_s     GRASPD_REQUEST_TIMEOUT_S    30
drain_delay_s         GRASPD_DRAIN_DELAY_S        0
shutdown_grace_s      GRASPD_SHUTDOWN_GRACE_S     30
api_keys              GRASPD_API_KEYS             (none: open)
api_keys_file         GRASPD_API_KEYS_FILE        (none)
tls_cert_file         GRASPD_TLS_CERT_FILE        (none: plaintext)
tls_key_file          GRASPD_TLS_KEY_FILE         (none)
tls_client_ca_file    GRASPD_TLS_CLIENT_CA_FILE   (none: no client certs)
models_dir            GRASPD_MODELS_DIR           the repository's models/
grasp_quality_model   GRASPD_GRASP_QUALITY_MODEL  pointnet_grasp/v1
shape_model           GRASPD_SHAPE_MODEL          socn/v1
relation_model        GRASPD_RELATION_MODEL       relation_mlp/v1
model_threads         GRASPD_MODEL_THREADS        1
====================  ==========================  ==========

Models: each ``*_model`` is a model directory (``model.onnx`` + ``model.json``)
relative to ``models_dir`` or absolute, or ``none`` to run without it (the
analytic scorer; shape class "unknown"; no relations). Every named model loads
at start-up; a missing or corrupt one stops ``graspd serve`` with a message
naming the file. ``model_threads`` is onnxruntime's intra-op thread count per
model (plans already run in parallel up to ``max_in_flight``).

``max_body_bytes`` caps an HTTP request body and is also the gRPC maximum
receive message size. ``max_list_points`` caps the JSON nested-list form of
``cloud.points`` (it is for hand-written requests; send base64 or binary for
anything bigger).

Operations: at most ``max_in_flight`` plans run at once per replica; one more
is refused at once (HTTP 429 with ``Retry-After: retry_after_s``, gRPC
RESOURCE_EXHAUSTED) instead of queueing. A REST plan not done within
``request_timeout_s`` answers 504; a gRPC plan honours the client's deadline.
On SIGTERM readiness turns NOT_SERVING / 503 at once, the listeners keep
serving for ``drain_delay_s`` (time for a balancer to notice), then stop
accepting; in-flight plans get up to ``shutdown_grace_s`` to finish.

Security: ``api_keys`` (comma separated) and/or ``api_keys_file`` (one key a
line) turn on API keys for plans and ``/metrics`` (HTTP ``x-api-key: K`` or
``Authorization: Bearer K``; gRPC metadata the same); health and readiness stay
open. ``tls_cert_file`` + ``tls_key_file`` (PEM) turn on TLS on both
transports; ``tls_client_ca_file`` also requires client certificates signed by
that CA (mutual TLS).
"""

from __future__ import annotations

import argparse
import os
from dataclasses import dataclass, field
from pathlib import Path
from typing import Mapping

from service.core.params import Limits
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR

ENV_PREFIX = "GRASPD_"


@dataclass(frozen=True)
class Settings:
    host: str = "0.0.0.0"
    http_port: int = 8000
    grpc_port: int = 50051
    limits: Limits = field(default_factory=Limits)
    max_list_points: int = 10_000
    grpc_workers: int = 0  # 0 = max_in_flight + 4 (health checks and refusals need threads too)
    log_level: str = "info"
    log_format: str = "json"
    max_in_flight: int = field(default_factory=lambda: os.cpu_count() or 1)
    retry_after_s: int = 1
    request_timeout_s: float = 30.0
    drain_delay_s: float = 0.0
    shutdown_grace_s: float = 30.0
    api_keys: tuple[str, ...] = ()
    tls_cert_file: str | None = None
    tls_key_file: str | None = None
    tls_client_ca_file: str | None = None
    models_dir: str = str(REPO_MODELS_DIR)
    grasp_quality_model: str = MODEL_SLOTS["grasp_quality"][1]
    shape_model: str = MODEL_SLOTS["shape_classifier"][1]
    relation_model: str = MODEL_SLOTS["relation"][1]
    model_threads: int = 1

    @property
    def model_selection(self) -> dict[str, str]:
        """``service.runtime.model_slots.load_models``'s slot -> directory mapping."""
        return {
            "grasp_quality": self.grasp_quality_model,
            "shape_classifier": self.shape_model,
            "relation": self.relation_model,
        }

    @property
    def grpc_max_message_bytes(self) -> int:
        return self.limits.max_body_bytes

    @property
    def grpc_threads(self) -> int:
        return self.grpc_workers or self.max_in_flight + 4

    @property
    def tls(self) -> bool:
        return self.tls_cert_file is not None

    def __repr__(self) -> str:  # never log the keys
        fields = {k: v for k, v in self.__dict__.items() if k != "api_keys"}
        return f"Settings({', '.join(f'{k}={v!r}' for k, v in fields.items())}, api_keys=<{len(self.api_keys)} keys>)"

    def __post_init__(self) -> None:
        for name in ("http_port", "grpc_port"):
            port = getattr(self, name)
            if not 0 <= port <= 65535:
                raise ValueError(f"{name} must be in [0, 65535], got {port}")
        for name, value in (
            ("max_points", self.limits.max_points),
            ("max_body_bytes", self.limits.max_body_bytes),
            ("max_list_points", self.max_list_points),
            ("max_in_flight", self.max_in_flight),
            ("model_threads", self.model_threads),
        ):
            if value < 1:
                raise ValueError(f"{name} must be >= 1, got {value}")
        for name in ("grpc_workers", "retry_after_s", "drain_delay_s", "shutdown_grace_s"):
            if getattr(self, name) < 0:
                raise ValueError(f"{name} must be >= 0, got {getattr(self, name)}")
        if self.request_timeout_s <= 0:
            raise ValueError(f"request_timeout_s must be > 0, got {self.request_timeout_s}")
        if self.log_format not in ("json", "text"):
            raise ValueError(f"log_format must be 'json' or 'text', got {self.log_format!r}")
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together")
        if self.tls_client_ca_file is not None and self.tls_cert_file is None:
            raise ValueError("tls_client_ca_file (mutual TLS) needs tls_cert_file and tls_key_file")
        for name in ("tls_cert_file", "tls_key_file", "tls_client_ca_file"):
            path = getattr(self, name)
            if path is not None and not Path(path).is_file():
                raise ValueError(f"{name}: no such file {path!r}")
        if any(not key or any(c.isspace() for c in key) for key in self.api_keys):
            raise ValueError("api_keys: keys must be non-empty and contain no whitespace")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``graspd serve`` flags; each defaults to its env var, then to ``Settings``."""
    parser.add_argument("--host", help="interface to bind both transports to [GRASPD_HOST, 0.0.0.0]")
    parser.add_argument("--http-port", type=int, help="REST port [GRASPD_HTTP_PORT, 8000]")
    parser.add_argument("--grpc-port", type=int, help="gRPC port [GRASPD_GRPC_PORT, 50051]")
    parser.add_argument("--max-points", type=int, help="most points per cloud [GRASPD_MAX_POINTS, 2000000]")
    parser.add_argument(
        "--max-body-bytes", type=int, help="largest HTTP body / gRPC message, bytes [GRASPD_MAX_BODY_BYTES, 64 MiB]"
    )
    parser.add_argument(
        "--max-list-points", type=int, help="most points as JSON nested lists [GRASPD_MAX_LIST_POINTS, 10000]"
    )
    parser.add_argument("--grpc-workers", type=int, help="gRPC worker threads [GRASPD_GRPC_WORKERS, max-in-flight + 4]")
    parser.add_argument("--log-level", help="debug|info|warning|error [GRASPD_LOG_LEVEL, info]")
    parser.add_argument("--log-format", help="json (one object a line) | text [GRASPD_LOG_FORMAT, json]")
    parser.add_argument(
        "--max-in-flight",
        type=int,
        help="most plans running at once; more are refused (429 / RESOURCE_EXHAUSTED) [GRASPD_MAX_IN_FLIGHT, CPU cores]",
    )
    parser.add_argument("--retry-after-s", type=int, help="Retry-After seconds on a 429 [GRASPD_RETRY_AFTER_S, 1]")
    parser.add_argument(
        "--request-timeout-s", type=float, help="REST plan timeout, s; then 504 [GRASPD_REQUEST_TIMEOUT_S, 30]"
    )
    parser.add_argument(
        "--drain-delay-s",
        type=float,
        help="after SIGTERM: seconds of serving while not ready, before the listeners close [GRASPD_DRAIN_DELAY_S, 0]",
    )
    parser.add_argument(
        "--shutdown-grace-s",
        type=float,
        help="after SIGTERM: seconds in-flight plans get to finish [GRASPD_SHUTDOWN_GRACE_S, 30]",
    )
    parser.add_argument(
        "--api-keys", help="comma-separated API keys; set = plans and /metrics need one [GRASPD_API_KEYS]"
    )
    parser.add_argument("--api-keys-file", help="file with one API key a line [GRASPD_API_KEYS_FILE]")
    parser.add_argument(
        "--tls-cert-file", help="PEM server certificate (chain): TLS on both transports [GRASPD_TLS_CERT_FILE]"
    )
    parser.add_argument("--tls-key-file", help="PEM private key of --tls-cert-file [GRASPD_TLS_KEY_FILE]")
    parser.add_argument(
        "--tls-client-ca-file",
        help="PEM CA: require client certificates it signed (mutual TLS) [GRASPD_TLS_CLIENT_CA_FILE]",
    )
    parser.add_argument(
        "--models-dir", help="where model directories are looked up [GRASPD_MODELS_DIR, the repository's models/]"
    )
    parser.add_argument(
        "--grasp-quality-model",
        help="grasp-quality model dir under --models-dir, or none [GRASPD_GRASP_QUALITY_MODEL, pointnet_grasp/v1]",
    )
    parser.add_argument("--shape-model", help="shape-classifier model dir, or none [GRASPD_SHAPE_MODEL, socn/v1]")
    parser.add_argument(
        "--relation-model", help="relation-network model dir, or none [GRASPD_RELATION_MODEL, relation_mlp/v1]"
    )
    parser.add_argument("--model-threads", type=int, help="onnxruntime threads per model [GRASPD_MODEL_THREADS, 1]")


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

    def optional_path(name: str) -> str | None:
        return pick(name, str, None) or None

    keys = [k.strip() for k in (pick("api_keys", str, "") or "").split(",") if k.strip()]
    keys_file = optional_path("api_keys_file")
    if keys_file is not None:
        try:
            keys += [
                line.strip()
                for line in Path(keys_file).read_text().splitlines()
                if line.strip() and not line.startswith("#")
            ]
        except OSError as exc:
            raise ValueError(f"api_keys_file: cannot read {keys_file!r}: {exc.strerror}") from None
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
        log_format=pick("log_format", str, defaults.log_format).lower(),
        max_in_flight=pick("max_in_flight", int, defaults.max_in_flight),
        retry_after_s=pick("retry_after_s", int, defaults.retry_after_s),
        request_timeout_s=pick("request_timeout_s", float, defaults.request_timeout_s),
        drain_delay_s=pick("drain_delay_s", float, defaults.drain_delay_s),
        shutdown_grace_s=pick("shutdown_grace_s", float, defaults.shutdown_grace_s),
        api_keys=tuple(dict.fromkeys(keys)),
        tls_cert_file=optional_path("tls_cert_file"),
        tls_key_file=optional_path("tls_key_file"),
        tls_client_ca_file=optional_path("tls_client_ca_file"),
        models_dir=pick("models_dir", str, defaults.models_dir),
        grasp_quality_model=pick("grasp_quality_model", str, defaults.grasp_quality_model),
        shape_model=pick("shape_model", str, defaults.shape_model),
        relation_model=pick("relation_model", str, defaults.relation_model),
        model_threads=pick("model_threads", int, defaults.model_threads),
    )
