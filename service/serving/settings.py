"""Server settings: declared once, in ``Settings``; ``graspd serve`` builds one frozen instance at start.

Each field's declaration (type, default, description with its unit, constraints)
is the only place a setting is written down. The ``graspd serve`` flags
(``add_arguments``: ``--`` + the field name with dashes), the environment
variables (``GRASPD_`` + the field name in capitals) and README's configuration
table (``settings_table_markdown``; print it with
``python -m service.serving.settings --markdown``) are all generated from it.

Nothing here runs at import time. Precedence: command-line flag, then the
``GRASPD_*`` environment variable (an empty one counts as unset), then the
default. ``settings_from`` is the one place the environment is read:
``Settings(...)`` itself takes only its arguments, so tests and in-process
servers get exactly the values they pass. A bad value raises ``ValueError``
with a message naming the setting (or the variable it came from), which
``graspd serve`` prints before exiting with code 2.

Models: each ``*_model`` is a model directory (``model.onnx`` + ``model.json``)
relative to ``models_dir`` or absolute, or ``none`` to run without it (the
analytic scorer; shape class "unknown"; no relations; no ``success`` scorer). ``success_calibration``
is a directory the same way, holding ``calibration.json`` (``service.runtime.success``);
``none`` runs without it: grasps carry no p_success (0) and nothing is declined
for a low one. Every named model loads at start-up; a missing or corrupt one
stops ``graspd serve`` with a message naming the file. ``model_threads`` is onnxruntime's intra-op thread count per
model (plans already run in parallel up to ``max_in_flight``).

``max_body_bytes`` caps an HTTP request body and is also the gRPC maximum
receive message size. ``max_list_points`` caps the JSON nested-list form of
``cloud.points`` (it is for hand-written requests; send base64 or binary for
anything bigger). ``max_points`` and ``max_body_bytes`` reach the pipeline as
one ``Limits`` (``Settings.limits``).

Operations: at most ``max_in_flight`` plans run at once per replica; one more
is refused at once (HTTP 429 with ``Retry-After: retry_after_s``, gRPC
RESOURCE_EXHAUSTED) instead of queueing. A REST plan not done within
``request_timeout_s`` answers 504; a gRPC plan honours the client's deadline.
On SIGTERM readiness turns NOT_SERVING / 503 at once, the listeners keep
serving for ``drain_delay_s`` (time for a balancer to notice), then stop
accepting; in-flight plans get up to ``shutdown_grace_s`` to finish.
``grpc_workers`` 0 means ``max_in_flight + 4``: health checks and refusals need
threads too.

Security: ``api_keys`` (comma separated) and/or ``api_keys_file`` (one key a
line, ``#`` starts a comment line) turn on API keys for plans and ``/metrics``
(HTTP ``x-api-key: K`` or ``Authorization: Bearer K``; gRPC metadata the same);
the two are merged, duplicates dropped; health and readiness stay open.
``tls_cert_file`` + ``tls_key_file`` (PEM) turn on TLS on both transports;
``tls_client_ca_file`` also requires client certificates signed by that CA
(mutual TLS). ``repr(settings)`` shows how many keys there are, never the keys.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import sys
from collections.abc import Iterator, Mapping
from pathlib import Path
from typing import Any, Literal

from pydantic import Field, ValidationError, ValidationInfo, field_validator, model_validator
from pydantic.fields import FieldInfo
from pydantic_core import ErrorDetails
from pydantic_settings import BaseSettings, PydanticBaseSettingsSource, SettingsConfigDict

from service.core.params import Limits
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR

ENV_PREFIX = "GRASPD_"
README_TABLE_START = "<!-- settings-table:start -->"
README_TABLE_END = "<!-- settings-table:end -->"


def _shown(default: str) -> dict[str, Any]:
    """``json_schema_extra`` for a default that reads better in words (markdown; help drops the backticks)."""
    return {"shown_default": default}


def _cpu_cores() -> int:
    return os.cpu_count() or 1


class Settings(BaseSettings):
    """Everything ``graspd serve`` can be told; see the module docstring for what the settings do together."""

    model_config = SettingsConfigDict(env_prefix=ENV_PREFIX, extra="forbid", frozen=True)

    host: str = Field(default="0.0.0.0", description="interface both transports bind to")
    http_port: int = Field(default=8000, ge=0, le=65535, description="REST port")
    grpc_port: int = Field(default=50051, ge=0, le=65535, description="gRPC port")
    max_points: int = Field(default=Limits().max_points, ge=1, description="most points per cloud")
    max_body_bytes: int = Field(
        default=Limits().max_body_bytes,
        ge=1,
        description="largest HTTP body / gRPC message, bytes",
        json_schema_extra=_shown("64 MiB"),
    )
    max_list_points: int = Field(default=10_000, ge=1, description="most points as JSON nested lists")
    max_in_flight: int = Field(
        default_factory=_cpu_cores,
        ge=1,
        description="most plans running at once; more are refused (429 / `RESOURCE_EXHAUSTED`)",
        json_schema_extra=_shown("CPU cores"),
    )
    retry_after_s: int = Field(default=1, ge=0, description="`Retry-After` on a 429, s")
    request_timeout_s: float = Field(default=30.0, gt=0, description="REST plan timeout (then 504), s")
    drain_delay_s: float = Field(
        default=0.0, ge=0, description="after SIGTERM: serving while not ready, before the listeners close, s"
    )
    shutdown_grace_s: float = Field(
        default=30.0, ge=0, description="after SIGTERM: time in-flight plans get to finish, s"
    )
    grpc_workers: int = Field(
        default=0,
        ge=0,
        description="gRPC worker threads (0: max-in-flight + 4)",
        json_schema_extra=_shown("max-in-flight + 4"),
    )
    log_level: str = Field(default="info", description="log level: debug, info, warning or error")
    log_format: Literal["json", "text"] = Field(
        default="json", description="log format: `json` (one object a line) or `text`"
    )
    api_keys: tuple[str, ...] = Field(
        default=(),
        description="API keys, comma separated; with any set, plans and /metrics need one",
        json_schema_extra=_shown("none (open)"),
    )
    api_keys_file: str | None = Field(
        default=None, description="API keys file, one a line (`#` comments); adds to api-keys"
    )
    tls_cert_file: str | None = Field(
        default=None,
        description="TLS server certificate (chain), PEM: TLS on both transports",
        json_schema_extra=_shown("none (plaintext)"),
    )
    tls_key_file: str | None = Field(default=None, description="TLS private key of the certificate, PEM")
    tls_client_ca_file: str | None = Field(
        default=None,
        description="client CA, PEM: require client certificates it signed (mutual TLS)",
        json_schema_extra=_shown("none (no client certificates)"),
    )
    models_dir: str = Field(
        default=str(REPO_MODELS_DIR),
        description="where model directories are looked up",
        json_schema_extra=_shown("the repository's `models/` (`/app/models` in the image)"),
    )
    grasp_quality_model: str = Field(
        default=MODEL_SLOTS["grasp_quality"].default,
        description="grasp-quality network: a directory under the models dir, or `none`",
    )
    shape_model: str = Field(default=MODEL_SLOTS["shape_classifier"].default, description="shape classifier, or `none`")
    relation_model: str = Field(default=MODEL_SLOTS["relation"].default, description="relation network, or `none`")
    success_calibration: str = Field(
        default=MODEL_SLOTS["grasp_success"].default,
        description="success calibration (score -> p_success): a directory with `calibration.json`, or `none`",
    )
    success_model: str = Field(
        default=MODEL_SLOTS["success_model"].default,
        description="executed-success network behind the `success` scorer, or `none`",
    )
    stacked_success_model: str = Field(
        default=MODEL_SLOTS["stacked_success_model"].default,
        description="executed-success network for objects resting on another object, or `none` (then the "
        "success model scores them too)",
    )
    proposal_model: str = Field(
        default=MODEL_SLOTS["grasp_proposal"].default,
        description="grasp-proposal network (GraphGrasp) behind `sample.proposal_weight` and "
        "`sample.candidates` graph, or `none`",
    )
    model_threads: int = Field(default=1, ge=1, description="onnxruntime threads per model")
    blas_threads: int = Field(
        default=1,
        ge=1,
        le=64,
        description="OpenBLAS threads (numpy's and scipy's matrix products); more only keep a core busy-waiting "
        "(service/runtime/blas_threads.py)",
    )
    jaw_check_threads: int = Field(
        default=2,
        ge=1,
        le=64,
        description="threads the sampler's jaw check splits a plan's candidate frames over, the plan's own among "
        "them (the same grasps; a share the busy pool has not started, the plan runs itself) "
        "(service/pipeline/jaw_check.py)",
    )
    plan_processes: int = Field(
        default=0,
        ge=0,
        le=64,
        description="helper processes that take a share of each plan's per-object work (completion, shape-classifier "
        "input, relation features, grasp sampling; the same plan), shared by the plans in flight; 0: each plan on "
        "its own thread alone",
    )

    @classmethod
    def settings_customise_sources(
        cls,
        settings_cls: type[BaseSettings],
        init_settings: PydanticBaseSettingsSource,
        env_settings: PydanticBaseSettingsSource,
        dotenv_settings: PydanticBaseSettingsSource,
        file_secret_settings: PydanticBaseSettingsSource,
    ) -> tuple[PydanticBaseSettingsSource, ...]:
        """Only the arguments: ``settings_from`` layers flags over the environment it is given."""
        return (init_settings,)

    @field_validator("log_level", "log_format", mode="before")
    @classmethod
    def _lower_case(cls, value: Any) -> Any:
        return value.lower() if isinstance(value, str) else value

    @field_validator("api_keys_file", "tls_cert_file", "tls_key_file", "tls_client_ca_file", mode="before")
    @classmethod
    def _empty_path_is_unset(cls, value: Any) -> Any:
        return value or None

    @field_validator("tls_cert_file", "tls_key_file", "tls_client_ca_file")
    @classmethod
    def _file_exists(cls, path: str | None, info: ValidationInfo) -> str | None:
        if path is not None and not Path(path).is_file():
            raise ValueError(f"{info.field_name}: no such file {path!r}")
        return path

    @model_validator(mode="before")
    @classmethod
    def _merge_api_keys(cls, data: Any) -> Any:
        """``api_keys`` (a tuple, or one comma-separated string from a flag or variable) plus ``api_keys_file``'s keys:
        one tuple, duplicates dropped."""
        if not isinstance(data, dict):
            return data
        keys = data.get("api_keys", ())
        if isinstance(keys, str):
            keys = [key.strip() for key in keys.split(",") if key.strip()]
        path = data.get("api_keys_file")
        if path:
            try:
                lines = Path(path).read_text().splitlines()
            except OSError as exc:
                raise ValueError(f"api_keys_file: cannot read {path!r}: {exc.strerror}") from None
            keys = [*keys, *(line.strip() for line in lines if line.strip() and not line.startswith("#"))]
        if isinstance(keys, list | tuple):
            data = {**data, "api_keys": tuple(dict.fromkeys(keys))}
        return data

    @field_validator("api_keys")
    @classmethod
    def _plain_keys(cls, keys: tuple[str, ...]) -> tuple[str, ...]:
        if any(not key or any(c.isspace() for c in key) for key in keys):
            raise ValueError("api_keys: keys must be non-empty and contain no whitespace")
        return keys

    @model_validator(mode="after")
    def _tls_files_go_together(self) -> Settings:
        if (self.tls_cert_file is None) != (self.tls_key_file is None):
            raise ValueError("tls_cert_file and tls_key_file go together")
        if self.tls_client_ca_file is not None and self.tls_cert_file is None:
            raise ValueError("tls_client_ca_file (mutual TLS) needs tls_cert_file and tls_key_file")
        return self

    def __setattr__(self, name: str, value: Any) -> None:
        # The same error as assigning to the other frozen value objects (Limits, PlanOptions: frozen dataclasses).
        raise dataclasses.FrozenInstanceError(f"cannot assign to field {name!r}: Settings are frozen")

    def __repr_args__(self) -> Iterator[tuple[str | None, Any]]:
        for name, value in super().__repr_args__():
            yield (name, f"<{len(value)} keys>") if name == "api_keys" else (name, value)

    @property
    def limits(self) -> Limits:
        """``max_points`` and ``max_body_bytes`` as the pipeline takes them."""
        return Limits(max_points=self.max_points, max_body_bytes=self.max_body_bytes)

    @property
    def model_selection(self) -> dict[str, str]:
        """``service.runtime.model_slots.load_models``'s slot -> directory mapping."""
        return {
            "grasp_quality": self.grasp_quality_model,
            "shape_classifier": self.shape_model,
            "relation": self.relation_model,
            "grasp_success": self.success_calibration,
            "success_model": self.success_model,
            "stacked_success_model": self.stacked_success_model,
            "grasp_proposal": self.proposal_model,
        }

    @property
    def grpc_max_message_bytes(self) -> int:
        return self.max_body_bytes

    @property
    def grpc_threads(self) -> int:
        return self.grpc_workers or self.max_in_flight + 4

    @property
    def tls(self) -> bool:
        return self.tls_cert_file is not None


def flag_name(name: str) -> str:
    return "--" + name.replace("_", "-")


def env_var(name: str) -> str:
    return ENV_PREFIX + name.upper()


def _parse_type(field: FieldInfo) -> type[int] | type[float] | type[str]:
    """What a flag or variable string is read as (lists and paths stay strings for the validators)."""
    if field.annotation is int:
        return int
    if field.annotation is float:
        return float
    return str


def shown_default(name: str, *, markdown: bool = False) -> str:
    """The default as the help and README show it: words where the field declares them, else the value."""
    field = Settings.model_fields[name]
    extra = field.json_schema_extra
    if isinstance(extra, dict) and isinstance(extra.get("shown_default"), str):
        text = str(extra["shown_default"])
        return text if markdown else text.replace("`", "")
    default = field.get_default(call_default_factory=False)
    if default is None:
        return "none"
    if isinstance(default, str):
        return f"`{default}`" if markdown else default
    return f"{default:g}" if isinstance(default, float) else str(default)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """The ``graspd serve`` flags, one per ``Settings`` field; unset flags are None (the environment decides)."""
    for name, field in Settings.model_fields.items():
        description = (field.description or name).replace("`", "").replace("%", "%%")
        parser.add_argument(
            flag_name(name),
            dest=name,
            type=_parse_type(field),
            help=f"{description} [{env_var(name)}, {shown_default(name)}]",
        )


def settings_from(args: argparse.Namespace | None = None, environ: Mapping[str, str] | None = None) -> Settings:
    """``Settings`` from parsed flags (None = unset) over the ``GRASPD_*`` variables of ``environ`` (``os.environ``).

    Raises ``ValueError`` naming the setting, or the variable whose text is not a number.
    """
    environ = os.environ if environ is None else environ
    values: dict[str, Any] = {}
    for name, field in Settings.model_fields.items():
        flag = getattr(args, name, None) if args is not None else None
        raw = environ.get(env_var(name), "")
        if flag is not None:
            values[name] = flag
        elif raw != "":
            parse = _parse_type(field)  # the same reading as the flag's
            try:
                values[name] = parse(raw)
            except ValueError:
                raise ValueError(f"{env_var(name)}: cannot read {raw!r} as {parse.__name__}") from None
    try:
        return Settings(**values)
    except ValidationError as exc:
        raise ValueError("; ".join(_explain(error) for error in exc.errors())) from None


def _bound(name: str, kind: str) -> Any:
    """The field's ``ge`` / ``le`` constraint (pydantic keeps them as metadata objects named by the keyword)."""
    return next((getattr(m, kind) for m in Settings.model_fields[name].metadata if hasattr(m, kind)), None)


def _explain(error: ErrorDetails) -> str:
    """One validation error as a sentence that starts with the setting's name."""
    name = ".".join(str(part) for part in error["loc"])
    ctx = error.get("ctx", {})
    value = error["input"]
    kind = error["type"]
    if kind == "value_error":  # the validators above: their messages already name the setting
        return str(ctx["error"])
    if kind in ("greater_than_equal", "less_than_equal") and name in Settings.model_fields:
        low, high = _bound(name, "ge"), _bound(name, "le")
        if low is not None and high is not None:  # a range (the ports): name both ends
            return f"{name} must be in [{low:g}, {high:g}], got {value}"
    if kind == "greater_than_equal":
        return f"{name} must be >= {ctx['ge']:g}, got {value}"
    if kind == "less_than_equal":
        return f"{name} must be <= {ctx['le']:g}, got {value}"
    if kind == "greater_than":
        return f"{name} must be > {ctx['gt']:g}, got {value}"
    if kind == "literal_error":
        return f"{name} must be {ctx['expected']}, got {value!r}"
    if kind == "extra_forbidden":
        return f"{name}: no such setting"
    return f"{name}: {error['msg']}, got {value!r}"


def settings_table_markdown() -> str:
    """README's configuration table, one row per ``Settings`` field."""
    rows = ["| setting | flag | environment | default |", "|---|---|---|---|"]
    for name, field in Settings.model_fields.items():
        description = (field.description or name).replace("|", "\\|")
        rows.append(
            f"| {description} | `{flag_name(name)}` | `{env_var(name)}` | {shown_default(name, markdown=True)} |"
        )
    return "\n".join(rows) + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python -m service.serving.settings", description="Print what the Settings declaration generates."
    )
    parser.add_argument(
        "--markdown",
        action="store_true",
        help=f"README's configuration table (it goes between {README_TABLE_START} and {README_TABLE_END})",
    )
    args = parser.parse_args(argv)
    if not args.markdown:
        parser.print_help()
        return 2
    sys.stdout.write(settings_table_markdown())
    return 0


if __name__ == "__main__":
    sys.exit(main())
