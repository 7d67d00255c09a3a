"""``service.serving.settings``: one declaration, and the flags, variables and README table made from it.

Precedence (flag over ``GRASPD_*`` over default) for each kind of field, a
message naming the setting for every bad value, the ``graspd serve`` flags and
README's table against the declaration, and a real ``graspd serve`` refusing a
bad value with exit code 2.
"""

from __future__ import annotations

import argparse
import dataclasses
import os
import re
import subprocess
import sys
from pathlib import Path

import pytest

from client.local_server import REPO_ROOT, graspd_command
from service.core.params import Limits
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR
from service.serving.settings import (
    README_TABLE_END,
    README_TABLE_START,
    Settings,
    add_arguments,
    settings_from,
    settings_table_markdown,
)

# The public names: scripts, compose files and manifests use them, so they must not drift.
FLAGS = (
    "--host",
    "--http-port",
    "--grpc-port",
    "--max-points",
    "--max-body-bytes",
    "--max-list-points",
    "--max-in-flight",
    "--retry-after-s",
    "--request-timeout-s",
    "--drain-delay-s",
    "--shutdown-grace-s",
    "--grpc-workers",
    "--log-level",
    "--log-format",
    "--api-keys",
    "--api-keys-file",
    "--tls-cert-file",
    "--tls-key-file",
    "--tls-client-ca-file",
    "--models-dir",
    "--grasp-quality-model",
    "--shape-model",
    "--relation-model",
    "--success-calibration",
    "--success-model",
    "--stacked-success-model",
    "--proposal-model",
    "--model-threads",
    "--blas-threads",
    "--jaw-check-threads",
    "--plan-processes",
)
DEFAULTS = {
    "host": "0.0.0.0",
    "http_port": 8000,
    "grpc_port": 50051,
    "max_points": 2_000_000,
    "max_body_bytes": 64 * 1024 * 1024,
    "max_list_points": 10_000,
    "max_in_flight": os.cpu_count() or 1,
    "retry_after_s": 1,
    "request_timeout_s": 30.0,
    "drain_delay_s": 0.0,
    "shutdown_grace_s": 30.0,
    "grpc_workers": 0,
    "log_level": "info",
    "log_format": "json",
    "api_keys": (),
    "api_keys_file": None,
    "tls_cert_file": None,
    "tls_key_file": None,
    "tls_client_ca_file": None,
    "models_dir": str(REPO_MODELS_DIR),
    "grasp_quality_model": MODEL_SLOTS["grasp_quality"][1],
    "shape_model": MODEL_SLOTS["shape_classifier"][1],
    "relation_model": MODEL_SLOTS["relation"][1],
    "success_calibration": MODEL_SLOTS["grasp_success"][1],
    "model_threads": 1,
    "blas_threads": 1,
    "plan_processes": 0,
}
SERVE_TIMEOUT_S = 60


def parse(argv: list[str]) -> argparse.Namespace:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    return parser.parse_args(argv)


def test_defaults_are_the_documented_ones() -> None:
    settings = settings_from(None, {})
    assert {name: getattr(settings, name) for name in DEFAULTS} == DEFAULTS
    assert settings == Settings()  # Settings(...) reads no environment: exactly its arguments
    assert settings.limits == Limits()
    assert settings.grpc_threads == settings.max_in_flight + 4 and not settings.tls


@pytest.mark.parametrize(
    ("name", "flag", "env", "expected_flag", "expected_env"),
    [
        ("http_port", "7001", "7002", 7001, 7002),  # int
        ("request_timeout_s", "2.5", "4", 2.5, 4.0),  # float
        ("host", "127.0.0.1", "::1", "127.0.0.1", "::1"),  # str
        ("log_format", "TEXT", "Json", "text", "json"),  # a choice, any case
        ("api_keys", "a,b", " c , d ,, c", ("a", "b"), ("c", "d")),  # comma-separated tuple
        ("max_points", "123", "456", 123, 456),  # reaches the pipeline as Limits
    ],
)
def test_flag_over_env_over_default(
    name: str, flag: str, env: str, expected_flag: object, expected_env: object
) -> None:
    flag_argv = [f"--{name.replace('_', '-')}", flag]
    environ = {f"GRASPD_{name.upper()}": env}
    assert getattr(settings_from(parse(flag_argv), environ), name) == expected_flag
    assert getattr(settings_from(parse([]), environ), name) == expected_env
    assert getattr(settings_from(parse([]), {}), name) == DEFAULTS[name]
    assert getattr(settings_from(parse([]), {f"GRASPD_{name.upper()}": ""}), name) == DEFAULTS[name]  # empty = unset


def test_optional_files_and_the_key_file(tmp_path: Path) -> None:
    cert, key, keys_file = tmp_path / "cert.pem", tmp_path / "key.pem", tmp_path / "keys"
    for path in (cert, key):
        path.write_text("not parsed here")
    keys_file.write_text("# a comment\nfile-key\n\n  a  \n")
    environ = {"GRASPD_TLS_CERT_FILE": "/elsewhere.pem", "GRASPD_TLS_KEY_FILE": str(key), "GRASPD_API_KEYS": "a,b"}
    settings = settings_from(parse(["--tls-cert-file", str(cert), "--api-keys-file", str(keys_file)]), environ)
    assert (settings.tls_cert_file, settings.tls_key_file, settings.tls) == (str(cert), str(key), True)
    assert settings.api_keys == ("a", "b", "file-key")  # merged, duplicates dropped, comments skipped
    assert settings.api_keys_file == str(keys_file)
    assert "file-key" not in repr(settings) and "<3 keys>" in repr(settings) and "file-key" not in str(settings)
    assert settings_from(parse(["--tls-cert-file", ""]), {}).tls_cert_file is None  # empty = unset


def test_settings_are_frozen_and_hashable() -> None:
    settings = Settings(http_port=0)
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.http_port = 1  # type: ignore[misc]
    assert hash(settings) == hash(Settings(http_port=0))
    assert Settings(grpc_workers=3).grpc_threads == 3


BAD_VALUES = [
    ({"GRASPD_HTTP_PORT": "65536"}, "http_port must be in [0, 65535], got 65536"),
    ({"GRASPD_GRPC_PORT": "-1"}, "grpc_port must be in [0, 65535], got -1"),
    ({"GRASPD_MAX_POINTS": "0"}, "max_points must be >= 1, got 0"),
    ({"GRASPD_MAX_BODY_BYTES": "0"}, "max_body_bytes must be >= 1, got 0"),
    ({"GRASPD_MAX_LIST_POINTS": "0"}, "max_list_points must be >= 1, got 0"),
    ({"GRASPD_MAX_IN_FLIGHT": "0"}, "max_in_flight must be >= 1, got 0"),
    ({"GRASPD_MODEL_THREADS": "0"}, "model_threads must be >= 1, got 0"),
    ({"GRASPD_GRPC_WORKERS": "-1"}, "grpc_workers must be >= 0, got -1"),
    ({"GRASPD_RETRY_AFTER_S": "-1"}, "retry_after_s must be >= 0, got -1"),
    ({"GRASPD_DRAIN_DELAY_S": "-0.5"}, "drain_delay_s must be >= 0, got -0.5"),
    ({"GRASPD_SHUTDOWN_GRACE_S": "-1"}, "shutdown_grace_s must be >= 0, got -1"),
    ({"GRASPD_REQUEST_TIMEOUT_S": "0"}, "request_timeout_s must be > 0, got 0"),
    ({"GRASPD_GRPC_PORT": "many"}, "GRASPD_GRPC_PORT: cannot read 'many' as int"),
    ({"GRASPD_MAX_IN_FLIGHT": "4.5"}, "GRASPD_MAX_IN_FLIGHT: cannot read '4.5' as int"),
    ({"GRASPD_REQUEST_TIMEOUT_S": "soon"}, "GRASPD_REQUEST_TIMEOUT_S: cannot read 'soon' as float"),
    ({"GRASPD_LOG_FORMAT": "xml"}, "log_format must be 'json' or 'text', got 'xml'"),
    ({"GRASPD_TLS_CERT_FILE": __file__}, "tls_cert_file and tls_key_file go together"),
    ({"GRASPD_TLS_KEY_FILE": __file__}, "tls_cert_file and tls_key_file go together"),
    ({"GRASPD_TLS_CLIENT_CA_FILE": __file__}, "tls_client_ca_file (mutual TLS) needs tls_cert_file and tls_key_file"),
    ({"GRASPD_TLS_CERT_FILE": "/no/cert.pem", "GRASPD_TLS_KEY_FILE": __file__}, "tls_cert_file: no such file"),
    ({"GRASPD_TLS_CERT_FILE": __file__, "GRASPD_TLS_KEY_FILE": "/no/key.pem"}, "tls_key_file: no such file"),
    (
        {"GRASPD_TLS_CERT_FILE": __file__, "GRASPD_TLS_KEY_FILE": __file__, "GRASPD_TLS_CLIENT_CA_FILE": "/no/ca"},
        "tls_client_ca_file: no such file",
    ),
    ({"GRASPD_API_KEYS_FILE": "/no/such/keys"}, "api_keys_file: cannot read '/no/such/keys'"),
    ({"GRASPD_API_KEYS": "one key"}, "api_keys: keys must be non-empty and contain no whitespace"),
]


@pytest.mark.parametrize(("environ", "message"), BAD_VALUES, ids=[m.split(" ")[0].rstrip(":") for _, m in BAD_VALUES])
def test_a_bad_value_names_the_setting(environ: dict[str, str], message: str) -> None:
    with pytest.raises(ValueError, match=re.escape(message)):
        settings_from(None, environ)


def test_a_bad_flag_value_names_the_setting_too() -> None:
    with pytest.raises(ValueError, match=re.escape("max_in_flight must be >= 1, got 0")):
        settings_from(parse(["--max-in-flight", "0"]), {"GRASPD_MAX_IN_FLIGHT": "2"})


def test_the_flags_are_generated_from_the_declaration() -> None:
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    actions = {action.dest: action for action in parser._actions if action.dest != "help"}
    assert tuple(flag for action in actions.values() for flag in action.option_strings) == FLAGS
    assert list(actions) == list(Settings.model_fields)
    for name, field in Settings.model_fields.items():
        action = actions[name]
        assert action.option_strings == [f"--{name.replace('_', '-')}"] and action.default is None
        assert action.type is (field.annotation if field.annotation in (int, float) else str), name
        assert action.help is not None and action.help.startswith((field.description or "").replace("`", ""))
        assert f"[GRASPD_{name.upper()}, " in action.help, action.help
    help_text = parser.format_help()
    for shown in ("[GRASPD_MAX_IN_FLIGHT, CPU cores]", "[GRASPD_HTTP_PORT, 8000]", "[GRASPD_MAX_BODY_BYTES, 64 MiB]"):
        assert shown in " ".join(help_text.split()), shown


def test_readme_table_is_the_generated_one() -> None:
    readme = (REPO_ROOT / "README.md").read_text()
    assert readme.count(README_TABLE_START) == 1 and readme.count(README_TABLE_END) == 1
    table = readme.split(README_TABLE_START, 1)[1].split(README_TABLE_END, 1)[0].strip("\n") + "\n"
    assert table == settings_table_markdown(), (
        "README.md's settings table differs from service/serving/settings.py: replace the lines between "
        f"{README_TABLE_START} and {README_TABLE_END} with the output of "
        "`.venv/bin/python -m service.serving.settings --markdown`"
    )
    assert len(settings_table_markdown().splitlines()) == 2 + len(Settings.model_fields)


def test_the_markdown_command_prints_the_table() -> None:
    result = subprocess.run(
        [sys.executable, "-m", "service.serving.settings", "--markdown"],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=SERVE_TIMEOUT_S,
    )
    assert result.returncode == 0 and result.stdout == settings_table_markdown(), result.stderr


@pytest.mark.parametrize(
    ("argv", "environ", "message"),
    [
        ([], {"GRASPD_MAX_IN_FLIGHT": "lots"}, "graspd serve: GRASPD_MAX_IN_FLIGHT: cannot read 'lots' as int"),
        ([], {"GRASPD_HTTP_PORT": "70000"}, "graspd serve: http_port must be in [0, 65535], got 70000"),
        (["--http-port", "x"], {}, "argument --http-port: invalid int value: 'x'"),
    ],
    ids=["env-not-a-number", "env-out-of-range", "flag-not-a-number"],
)
def test_serve_refuses_a_bad_value_with_exit_code_2(argv: list[str], environ: dict[str, str], message: str) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("GRASPD_")}
    result = subprocess.run(
        [*graspd_command(), "serve", "--host", "127.0.0.1", *argv],
        cwd=REPO_ROOT,
        capture_output=True,
        text=True,
        timeout=SERVE_TIMEOUT_S,
        env={**env, "PYTHONPATH": str(REPO_ROOT), "GRASPD_HTTP_PORT": "0", "GRASPD_GRPC_PORT": "0", **environ},
    )
    assert result.returncode == 2, result.stderr
    assert message in result.stderr and "Traceback" not in result.stderr, result.stderr
