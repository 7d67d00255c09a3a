"""The client side of API keys and mutual TLS, against one real ``graspd serve`` that has both on.

The server (``LocalServer``: the console script in a subprocess on loopback) requires
the API key ``KEY`` and a client certificate signed by the test CA (``tests/certs.py``).
``graspd plan`` (in process and as the real console script), ``PlanningClient`` and
``graspd bench sim`` must plan through it over gRPC and REST (https) with the key and
the client certificate, and fail with one clear line, not a traceback, without them.
Failures use ``--retries 0`` (and a recorded sleep) so no test waits on back-off.
"""

from __future__ import annotations

import json
import os
import subprocess
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
from certs import Certs, make_certs
from loopback import READY_TIMEOUT_S, table_scene

from client import plan_cli
from client.bench import cli as bench_cli
from client.credentials import API_KEY_ENV, Credentials, CredentialsError
from client.graspd_client import PlanError
from client.local_server import REPO_ROOT, LocalServer, graspd_command
from client.planning import PlanningClient

KEY = "robot-key-1"
TRANSPORTS = ("grpc", "rest")


@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory) -> Certs:
    return make_certs(tmp_path_factory.mktemp("certs"))


@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory, certs: Certs) -> Iterator[LocalServer]:
    """API keys and mutual TLS on both transports."""
    server = LocalServer(
        tmp_path_factory.mktemp("guarded") / "serve.log",
        extra_args=[
            "--tls-cert-file",
            certs.server_cert,
            "--tls-key-file",
            certs.server_key,
            "--tls-client-ca-file",
            certs.ca,
            "--log-level",
            "warning",
        ],
        env={"GRASPD_API_KEYS": KEY},
        ready_timeout_s=READY_TIMEOUT_S,
        tls_ca=certs.ca,
        tls_cert=certs.client_cert,
        tls_key=certs.client_key,
    )
    with server:
        yield server


@pytest.fixture(scope="module")
def cloud_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    path = tmp_path_factory.mktemp("cloud") / "table.npy"
    np.save(path, table_scene())
    return path


@pytest.fixture(autouse=True)
def no_key_in_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    """Each test says where its key comes from."""
    monkeypatch.delenv(API_KEY_ENV, raising=False)


def target(server: LocalServer, transport: str) -> str:
    return server.grpc_target if transport == "grpc" else server.http_url


def tls_flags(certs: Certs, *, client_cert: bool = True) -> list[str]:
    flags = ["--tls-ca", certs.ca]
    if client_cert:
        flags += ["--tls-cert", certs.client_cert, "--tls-key", certs.client_key]
    return flags


def one_line(text: str) -> str:
    lines = text.strip().splitlines()
    assert len(lines) == 1, text
    assert "Traceback" not in text
    return lines[0]


# graspd plan ----------------------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_plan_cli_plans_with_the_key_and_a_client_certificate(
    transport: str, guarded: LocalServer, certs: Certs, cloud_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "plan.json"
    argv = [str(cloud_file), "--server", target(guarded, transport), "--api-key", KEY, *tls_flags(certs)]
    assert plan_cli.main([*argv, "--json", str(out), "--top", "2", "--retries", "0"]) == 0
    assert json.loads(out.read_text())["grasps"]


def test_plan_cli_upgrades_an_http_url_to_https_with_tls_files(
    guarded: LocalServer, certs: Certs, cloud_file: Path
) -> None:
    plain_url = guarded.http_url.replace("https://", "http://")
    assert plan_cli.main([str(cloud_file), "--server", plain_url, "--api-key", KEY, *tls_flags(certs)]) == 0


def test_plan_console_script_reads_the_key_from_the_environment(
    guarded: LocalServer, certs: Certs, cloud_file: Path, tmp_path: Path
) -> None:
    out = tmp_path / "plan.json"
    command = [*graspd_command(), "plan", str(cloud_file), "--server", guarded.grpc_target, *tls_flags(certs)]
    env = dict(os.environ, PYTHONPATH=str(REPO_ROOT))
    done = subprocess.run(
        [*command, "--json", str(out)], env={**env, API_KEY_ENV: KEY}, capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    assert json.loads(out.read_text())["grasps"]
    refused = subprocess.run(command, env=env, capture_output=True, text=True, timeout=60)
    assert refused.returncode == 1
    assert "UNAUTHENTICATED" in one_line(refused.stderr)


# Placeholders for the test certificates' paths in the flags below.
PATHS = {"CA": "ca", "CERT": "client_cert", "CLIENT_KEY": "client_key", "OTHER_CA": "other_ca"}
CLIENT_CERT = ["--tls-cert", "CERT", "--tls-key", "CLIENT_KEY"]


@pytest.mark.parametrize("transport", TRANSPORTS)
@pytest.mark.parametrize(
    ("flags", "code", "hint"),
    [
        (["--tls-ca", "CA", *CLIENT_CERT], "UNAUTHENTICATED", "no API key given"),
        (["--api-key", "nope", "--tls-ca", "CA", *CLIENT_CERT], "UNAUTHENTICATED", "refused the API key"),
        (["--api-key", KEY, "--tls-ca", "CA"], "UNAVAILABLE", "pass --tls-cert and --tls-key"),
        (["--api-key", KEY, "--tls-ca", "OTHER_CA", *CLIENT_CERT], "UNAVAILABLE", "--tls-ca is not the CA"),
    ],
    ids=["no key", "wrong key", "no client certificate", "untrusted server"],
)
def test_plan_cli_refusals_are_one_clear_line(
    transport: str,
    flags: list[str],
    code: str,
    hint: str,
    guarded: LocalServer,
    certs: Certs,
    cloud_file: Path,
    capsys: pytest.CaptureFixture[str],
) -> None:
    flags = [getattr(certs, PATHS[flag]) if flag in PATHS else flag for flag in flags]
    argv = [str(cloud_file), "--server", target(guarded, transport), *flags, "--retries", "0", "--timeout", "10"]
    assert plan_cli.main(argv) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("graspd plan: ") and code in line and hint in line, line


def test_plan_cli_rejects_unusable_credential_files(
    certs: Certs, cloud_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    missing = str(tmp_path / "missing.pem")
    cases = {
        "cannot read": ["--tls-ca", missing],
        "go together": ["--tls-ca", certs.ca, "--tls-cert", certs.client_cert],
        "not a PEM": ["--tls-ca", str(cloud_file)],
        "its private key": ["--tls-ca", certs.ca, "--tls-cert", certs.client_cert, "--tls-key", certs.server_key],
    }
    for expected, flags in cases.items():
        assert plan_cli.main([str(cloud_file), "--server", "127.0.0.1:1", *flags]) == 2
        line = one_line(capsys.readouterr().err)
        assert expected in line, line


# PlanningClient -------------------------------------------------------------------------
@pytest.mark.parametrize("transport", TRANSPORTS)
def test_planning_client_passes_the_credentials_to_either_transport(
    transport: str, guarded: LocalServer, certs: Certs
) -> None:
    files = Credentials(None, certs.ca, certs.client_cert, certs.client_key).tls_files()
    with PlanningClient(target(guarded, transport), api_key=KEY, **files) as client:
        assert client.transport == transport and client.ready()
        client.check_ready()
        assert client.plan(table_scene())["grasps"]

    sleeps: list[float] = []
    for api_key in (None, "wrong"):
        with (
            PlanningClient(target(guarded, transport), api_key=api_key, sleep=sleeps.append, **files) as client,
            pytest.raises(PlanError) as refused,
        ):
            client.plan(table_scene())
        assert refused.value.code == "UNAUTHENTICATED"
        assert refused.value.http_status == (401 if transport == "rest" else None)
    assert sleeps == []  # a refusal is not retried

    with (
        PlanningClient(target(guarded, transport), api_key=KEY, tls_ca=certs.ca, retries=0) as client,
        pytest.raises(PlanError) as no_certificate,
    ):
        client.plan(table_scene())
    assert no_certificate.value.code == "UNAVAILABLE"


@pytest.mark.parametrize("transport", TRANSPORTS)
def test_planning_client_does_not_retry_an_untrusted_server(transport: str, guarded: LocalServer, certs: Certs) -> None:
    sleeps: list[float] = []
    untrusted = Credentials(KEY, certs.other_ca, certs.client_cert, certs.client_key)
    with PlanningClient(target(guarded, transport), sleep=sleeps.append, **untrusted.client_kwargs()) as client:
        with pytest.raises(PlanError) as error:
            client.plan(table_scene())
        assert not client.ready()
    assert error.value.code == "UNAVAILABLE" and sleeps == []


def test_planning_client_reads_the_files_when_it_is_made(tmp_path: Path, certs: Certs) -> None:
    with pytest.raises(CredentialsError, match="tls_ca"):
        PlanningClient("127.0.0.1:1", tls_ca=str(tmp_path / "missing.pem"))
    with pytest.raises(CredentialsError, match="go together"):
        PlanningClient("https://127.0.0.1:1", tls_key=certs.client_key)
    assert KEY not in repr(Credentials(KEY, certs.ca))


# graspd bench sim -----------------------------------------------------------------------
# One pile round, one planner, a thinned cloud, no images: the smallest real run.
TINY_SIM = [
    "sim",
    "--scene",
    "pile",
    "--rounds",
    "1",
    "--planners",
    "default",
    "--max-points",
    "15000",
    "--images",
    "0",
    "--quiet",
]


def test_bench_sim_plans_through_the_guarded_server(guarded: LocalServer, certs: Certs, tmp_path: Path) -> None:
    out = tmp_path / "sim"
    argv = [
        *TINY_SIM,
        *["--objects-per-scene", "2", "--seed", "1", "--max-attempts", "1"],
        *["--grpc", guarded.grpc_target, "--api-key", KEY, *tls_flags(certs), "--out", str(out)],
    ]
    assert bench_cli.main(argv) == 0
    report = json.loads((out / "results.json").read_text())
    assert report["attempts"] and all("outcome" in row and "error" not in row for row in report["attempts"])
    assert all(row["candidates"] >= 1 for row in report["attempts"])
    assert report["rounds"][0]["end"] != "error"


def test_bench_sim_stops_on_a_refused_key(
    guarded: LocalServer, certs: Certs, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    argv = [
        *TINY_SIM,
        *["--objects-per-scene", "1", "--transport", "rest"],
        *["--http", guarded.http_url, "--api-key", "wrong", *tls_flags(certs), "--out", str(tmp_path / "sim")],
    ]
    assert bench_cli.main(argv) == 1
    line = one_line(capsys.readouterr().err)
    assert line.startswith("graspd bench sim: ") and "UNAUTHENTICATED" in line, line


# graspd bench latency -------------------------------------------------------------------
def test_bench_latency_round_trips_through_the_guarded_server(
    guarded: LocalServer, certs: Certs, tmp_path: Path
) -> None:
    out = tmp_path / "latency"
    argv = [
        "latency",
        "--repeats",
        "1",
        "--sizes",
        "2000",
        "--scorers",
        "analytic",
        "--quiet",
        "--out",
        str(out),
        "--http",
        guarded.http_url,
        "--grpc",
        guarded.grpc_target,
        "--api-key",
        KEY,
        *tls_flags(certs),
    ]
    assert bench_cli.main(argv) == 0
    round_trips = json.loads((out / "latency.json").read_text())["round_trips"]["2000"]
    assert all(cell["median_ms"] > 0 for cell in round_trips.values()) and len(round_trips) == 4
