"""Operating graspd, against real ``graspd serve`` subprocesses on loopback.

Request ids, JSON logs, API keys, per-request deadlines, the in-flight bound and
its overload answer, TLS and mutual TLS (certificates made here), graceful
shutdown on SIGTERM. No mocks over the wire; the only in-process checks are
the "a plan past its deadline is not started" ones (a direct servicer call).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, cast

import grpc
import httpx
import numpy as np
import pytest
from certs import make_certs
from loopback import READY_TIMEOUT_S, SLOW_PLAN, table_scene

from client.graspd_client import GrpcClient, PlanError, RestClient, npy_bytes, ssl_context
from client.local_server import LocalServer, graspd_command
from service.core.params import Limits, PlanOptions
from service.proto import graspd_pb2, graspd_pb2_grpc
from service.scenes import synthetic
from service.serving import dataplane
from service.serving.grpc.server import GraspPlannerServicer
from service.serving.metrics import Metrics
from service.serving.settings import Settings, add_arguments, settings_from

KEYS = ("key-one", "key-two")
# SLOW (loopback.SLOW_PLAN) must outlast the 2 s request timeout and leave time for four
# refused requests beside it; two DRAIN_PLANs (twice the orientations) must still be
# running a few seconds after SIGTERM. `pytest tests/test_operations.py --durations=5`
# on a 2-core x86_64 VM: the REST timeout test 11.7 s, the drain test 34.9 s. The grace
# period is far above that because 1000 seeds x 32 orientations of the slower sampler of
# old, two at a time, outlived a 60 s grace on a slower CI machine.
SLOW = SLOW_PLAN
DRAIN_PLAN = {"voxel_size": 0.002, "sampling": {"seeds_per_object": 2000, "orientations": 64}, "scorer": "analytic"}
BIG_LIMITS = ["--max-points", "400000", "--max-body-bytes", str(8 << 20)]


@pytest.fixture(scope="module")
def slow_cloud() -> np.ndarray:
    return synthetic.render_point_cloud(synthetic.standard_scene(0)).points_world.astype("<f4")


def in_flight(url: str, api_key: str | None = None, **kwargs) -> int:
    headers = {"x-api-key": api_key} if api_key else {}
    text = httpx.get(f"{url}/metrics", headers=headers, timeout=5, **kwargs).text
    found = re.search(r"^graspd_plans_in_flight (\S+)$", text, re.M)
    assert found is not None, "graspd_plans_in_flight is missing from /metrics"
    return int(float(found.group(1)))


def wait_for(condition, timeout_s: float = 60.0, what: str = "condition") -> None:
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if condition():
            return
        time.sleep(0.05)
    raise AssertionError(f"timed out after {timeout_s} s waiting for {what}")


def planning_thread(
    make_client: Callable[[], Any], cloud: np.ndarray, options: dict, results: dict[str, object], key: str
) -> threading.Thread:
    """A thread (not started) that plans once with a client of ``make_client`` and leaves the
    response, or the exception, in ``results[key]`` for the test to assert on."""

    def run() -> None:
        try:
            with make_client() as client:
                results[key] = client.plan(cloud, options)
        except Exception as exc:  # noqa: BLE001 (reported by the test's assertions)
            results[key] = exc

    return threading.Thread(target=run)


def assert_no_internals(text: str) -> None:
    for marker in ("Traceback", 'File "', "/service/", ".py", "Exception"):
        assert marker not in text, text


# Request ids (the shared session server) --------------------------------------------
def test_rest_request_id_is_echoed_or_made(server, scene_points) -> None:
    with RestClient(server.http_url) as client:
        client.plan(scene_points, {"seed": 1}, request_id="robot-7.pick-0042")
        assert client.last_request_id == "robot-7.pick-0042"
        client.plan(scene_points, {"seed": 1})
        assert re.fullmatch(r"[0-9a-f]{32}", client.last_request_id or "")
        with pytest.raises(PlanError) as error:
            client.plan(scene_points, {"voxel_size": -1.0}, request_id="bad id with spaces")
        assert re.fullmatch(r"[0-9a-f]{32}", error.value.request_id or "")  # an unsafe id is replaced
    assert (
        httpx.get(f"{server.http_url}/healthz", headers={"x-request-id": "probe-1"}).headers["x-request-id"]
        == "probe-1"
    )


def test_grpc_request_id_in_initial_and_trailing_metadata(server, scene_points) -> None:
    with GrpcClient(server.grpc_target) as client:
        request = client.request(scene_points, {"seed": 1})
        _response, call = graspd_pb2_grpc.GraspPlannerStub(client.channel).Plan.with_call(
            request, metadata=[("x-request-id", "cell-3:42")], timeout=30
        )
        assert dict(call.initial_metadata())["x-request-id"] == "cell-3:42"
        assert dict(call.trailing_metadata())["x-request-id"] == "cell-3:42"
        with pytest.raises(PlanError) as error:
            client.plan(scene_points, {"voxel_size": -1.0})
        assert re.fullmatch(r"[0-9a-f]{32}", error.value.request_id or "")


# API keys, deadlines, overload, logs (one server: 1 plan in flight, 2 s REST timeout) -
@pytest.fixture(scope="module")
def guarded(tmp_path_factory: pytest.TempPathFactory):
    server = LocalServer(
        tmp_path_factory.mktemp("guarded") / "serve.log",
        extra_args=[
            "--max-in-flight",
            "1",
            "--request-timeout-s",
            "2",
            "--retry-after-s",
            "3",
            "--log-level",
            "info",
            *BIG_LIMITS,
        ],
        env={"GRASPD_API_KEYS": ",".join(KEYS), "GRASPD_LOG_FORMAT": "json"},
        ready_timeout_s=READY_TIMEOUT_S,
    ).start()
    try:
        yield server
    finally:
        server.stop()


def test_api_keys_guard_plans_and_metrics_but_not_health_rest(guarded) -> None:
    body = {"cloud": {"points": ""}}
    for headers in (
        {},
        {"x-api-key": "wrong"},
        {"authorization": "Bearer wrong"},
        {"authorization": "Basic a2V5LW9uZQ=="},
    ):
        response = httpx.post(f"{guarded.http_url}/v1/plan", json=body, headers=headers, timeout=30)
        assert response.status_code == 401, headers
        assert response.headers["www-authenticate"].startswith("Bearer")
        assert response.json()["code"] == "UNAUTHENTICATED" and response.json()["field"] == "api_key"
        assert "x-api-key" in response.json()["message"]
    assert httpx.get(f"{guarded.http_url}/metrics").status_code == 401
    for key in KEYS:
        assert httpx.get(f"{guarded.http_url}/metrics", headers={"x-api-key": key}).status_code == 200
    for path in ("/healthz", "/readyz", "/openapi.json"):
        assert httpx.get(f"{guarded.http_url}{path}").status_code == 200, path
    # The right key gets through to the pipeline (which then says what is wrong with the cloud).
    response = httpx.post(
        f"{guarded.http_url}/v1/plan", json=body, headers={"authorization": "Bearer key-two"}, timeout=30
    )
    assert response.status_code == 400 and response.json()["field"] == "cloud.points"
    with RestClient(guarded.http_url, api_key="key-one") as client:
        assert client.plan(table_scene())["grasps"]


def test_api_keys_guard_grpc_plan_but_not_health(guarded) -> None:
    with GrpcClient(guarded.grpc_target) as client:
        with pytest.raises(PlanError) as error:
            client.plan(table_scene())
        assert error.value.code == "UNAUTHENTICATED"
        assert client.health("") == "SERVING"
    with GrpcClient(guarded.grpc_target, api_key="wrong") as client, pytest.raises(PlanError) as error:
        client.plan(table_scene())
    assert error.value.code == "UNAUTHENTICATED"
    with GrpcClient(guarded.grpc_target, api_key="key-two") as client:
        assert client.plan(table_scene())["grasps"]


def test_overload_is_refused_at_once_with_retry_after(guarded, slow_cloud) -> None:
    result: dict = {}

    def slow_plan() -> None:
        with GrpcClient(guarded.grpc_target, api_key=KEYS[0], timeout=120) as client:
            result["plan"] = client.plan(slow_cloud, SLOW)

    worker = threading.Thread(target=slow_plan)
    worker.start()
    try:
        wait_for(lambda: in_flight(guarded.http_url, KEYS[0]) == 1, what="the slow plan to start")
        start = time.perf_counter()
        response = httpx.post(
            f"{guarded.http_url}/v1/plan",
            json={"cloud": {"points": ""}, "options": {}},
            headers={"x-api-key": KEYS[0]},
            timeout=30,
        )
        # An empty cloud is refused before it needs a slot; a real one must get the 429.
        assert response.status_code == 400
        with RestClient(guarded.http_url, api_key=KEYS[0]) as client, pytest.raises(PlanError) as rest_error:
            client.plan(table_scene())
        assert rest_error.value.http_status == 429 and rest_error.value.code == "RESOURCE_EXHAUSTED"
        assert "1 plans are already in flight" in rest_error.value.message
        raw = httpx.post(
            f"{guarded.http_url}/v1/plan",
            content=npy_bytes(table_scene()),
            headers={"x-api-key": KEYS[0], "content-type": "application/octet-stream"},
            timeout=30,
        )
        assert raw.status_code == 429 and raw.headers["retry-after"] == "3"
        assert_no_internals(raw.text)
        with GrpcClient(guarded.grpc_target, api_key=KEYS[0]) as grpc_client, pytest.raises(PlanError) as grpc_error:
            grpc_client.plan(table_scene())
        assert grpc_error.value.code == "RESOURCE_EXHAUSTED" and "in flight" in grpc_error.value.message
        assert time.perf_counter() - start < 5.0  # refused, not queued behind the slow plan
        # Health answers while the replica is saturated.
        assert httpx.get(f"{guarded.http_url}/readyz", timeout=5).status_code == 200
    finally:
        worker.join(120)
    assert result["plan"]["grasps"]
    text = httpx.get(f"{guarded.http_url}/metrics", headers={"x-api-key": KEYS[0]}).text
    assert re.search(r"^graspd_overloaded_total [1-9]", text, re.M)
    with RestClient(guarded.http_url, api_key=KEYS[0]) as client:
        assert client.plan(table_scene())["grasps"]  # the slot is free again


def test_rest_request_timeout_is_a_504_with_a_clear_body(guarded, slow_cloud) -> None:
    wait_for(lambda: in_flight(guarded.http_url, KEYS[0]) == 0, what="an idle replica")
    start = time.perf_counter()
    with RestClient(guarded.http_url, api_key=KEYS[0], timeout=60) as client, pytest.raises(PlanError) as error:
        client.plan(slow_cloud, SLOW)
    elapsed = time.perf_counter() - start
    assert error.value.http_status == 504 and error.value.code == "DEADLINE_EXCEEDED"
    assert "request timeout of 2 s" in error.value.message
    assert elapsed < 2.0 + 3.0  # answered at the timeout, not when the plan is done
    assert_no_internals(error.value.message)
    wait_for(lambda: in_flight(guarded.http_url, KEYS[0]) == 0, timeout_s=120, what="the abandoned plan to finish")


def test_grpc_deadline_is_honoured(guarded, slow_cloud) -> None:
    wait_for(lambda: in_flight(guarded.http_url, KEYS[0]) == 0, what="an idle replica")
    with GrpcClient(guarded.grpc_target, api_key=KEYS[0]) as client:
        start = time.perf_counter()
        with pytest.raises(PlanError) as error:
            client.plan(slow_cloud, SLOW, timeout=0.5)
        assert error.value.code == "DEADLINE_EXCEEDED"
        assert time.perf_counter() - start < 3.0
    # The server notices too: the answer is dropped and counted as DEADLINE_EXCEEDED.
    wait_for(lambda: in_flight(guarded.http_url, KEYS[0]) == 0, timeout_s=120, what="the plan to finish")
    wait_for(
        lambda: (
            'graspd_requests_total{status="DEADLINE_EXCEEDED",transport="grpc"}'
            in httpx.get(f"{guarded.http_url}/metrics", headers={"x-api-key": KEYS[0]}).text
        ),
        timeout_s=10,
        what="the server to count the deadline",
    )


def test_logs_are_json_with_the_request_id(guarded) -> None:
    with RestClient(guarded.http_url, api_key=KEYS[0]) as client:
        client.plan(table_scene(), request_id="log-check-rest")
    with GrpcClient(guarded.grpc_target, api_key=KEYS[0]) as client:
        client.plan(table_scene(), request_id="log-check-grpc")
    time.sleep(0.3)
    lines = [line for line in Path(guarded.log_path).read_text().splitlines() if line.strip()]
    entries = [json.loads(line) for line in lines]  # every line is one JSON object
    assert all({"ts", "level", "logger", "msg"} <= set(entry) for entry in entries)
    rest = [e for e in entries if e.get("request_id") == "log-check-rest" and e["logger"] == "graspd.access"]
    grpc_lines = [e for e in entries if e.get("request_id") == "log-check-grpc" and e["logger"] == "graspd.access"]
    assert rest and rest[0]["status"] == 200 and rest[0]["path"] == "/v1/plan" and rest[0]["duration_ms"] > 0
    assert grpc_lines and grpc_lines[0]["status"] == "OK" and grpc_lines[0]["transport"] == "grpc"
    assert not any(key in line for line in lines for key in KEYS)  # keys never logged


# A plan past its deadline is not started (direct servicer call) ---------------------
class _Context:
    """The part of ``grpc.ServicerContext`` the servicer uses, recording what it sets."""

    def __init__(self, remaining: float | None) -> None:
        self.remaining = remaining
        self.code: grpc.StatusCode | None = None
        self.details: str | None = None

    def invocation_metadata(self):
        return ()

    def send_initial_metadata(self, metadata) -> None:
        pass

    def set_trailing_metadata(self, metadata) -> None:
        pass

    def time_remaining(self):
        return self.remaining

    def set_code(self, code) -> None:
        self.code = code

    def set_details(self, details) -> None:
        self.details = details

    def peer(self) -> str:
        return "test"


def as_servicer_context(context: _Context) -> grpc.ServicerContext:
    """The servicer only calls what ``_Context`` has; the cast says so to the type checker."""
    return cast(grpc.ServicerContext, context)


def test_a_plan_past_its_deadline_is_not_started() -> None:
    planner = dataplane.Planner(Limits(), Metrics(), max_in_flight=2)
    planner.warm_up()
    servicer = GraspPlannerServicer(planner)
    # A cloud plan() refuses (no finite point): DEADLINE_EXCEEDED rather than INVALID_ARGUMENT
    # shows the plan was never started.
    unplannable = np.full((10, 3), np.nan, dtype="<f4")
    request = graspd_pb2.PlanRequest(cloud=graspd_pb2.PointCloud(points=unplannable.tobytes()))
    context = _Context(remaining=-0.1)
    servicer.Plan(request.SerializeToString(), as_servicer_context(context))
    assert context.code == grpc.StatusCode.DEADLINE_EXCEEDED and "not run" in str(context.details)
    with pytest.raises(dataplane.DeadlineExceeded):
        planner.plan(unplannable, PlanOptions(), deadline=time.monotonic() - 1)
    context = _Context(remaining=30.0)  # with time left the same request reaches plan(), which refuses it
    servicer.Plan(request.SerializeToString(), as_servicer_context(context))
    assert context.code == grpc.StatusCode.INVALID_ARGUMENT and str(context.details).startswith("cloud.points")
    context = _Context(remaining=None)
    servicer.Plan(b"\xff\xff\xff not a protobuf", as_servicer_context(context))
    assert context.code == grpc.StatusCode.INVALID_ARGUMENT and str(context.details).startswith("request:")


# TLS and mutual TLS ---------------------------------------------------------------------
@pytest.fixture(scope="module")
def certs(tmp_path_factory: pytest.TempPathFactory):
    return make_certs(tmp_path_factory.mktemp("certs"))


@pytest.mark.parametrize("mutual", [False, True], ids=["tls", "mtls"])
def test_tls_on_both_transports(mutual, certs, tmp_path) -> None:
    args = ["--tls-cert-file", certs.server_cert, "--tls-key-file", certs.server_key, "--log-level", "warning"]
    if mutual:
        args += ["--tls-client-ca-file", certs.ca]
    client_files = {
        "tls_ca": certs.ca,
        "tls_cert": certs.client_cert if mutual else None,
        "tls_key": certs.client_key if mutual else None,
    }
    with LocalServer(
        tmp_path / "serve.log", extra_args=args, ready_timeout_s=READY_TIMEOUT_S, **client_files
    ) as server:
        assert server.http_url.startswith("https://")
        with RestClient(server.http_url, **client_files) as client:
            assert client.plan(table_scene())["grasps"]
        with GrpcClient(server.grpc_target, **client_files) as client:
            assert client.plan(table_scene())["grasps"]
        # Plaintext is refused on both.
        with pytest.raises(httpx.HTTPError):
            httpx.get(server.http_url.replace("https://", "http://") + "/healthz", timeout=5).raise_for_status()
        with GrpcClient(server.grpc_target) as plain, pytest.raises(PlanError) as error:
            plain.plan(table_scene(), timeout=5)
        assert error.value.code == "UNAVAILABLE"
        # A server certificate from another CA is not trusted by the client.
        with pytest.raises(httpx.HTTPError):
            httpx.get(f"{server.http_url}/healthz", verify=_context(certs.other_ca), timeout=5)
        if mutual:  # no client certificate: the handshake fails on both transports
            with pytest.raises(httpx.HTTPError):
                httpx.get(f"{server.http_url}/healthz", verify=_context(certs.ca), timeout=5).raise_for_status()
            with GrpcClient(server.grpc_target, tls_ca=certs.ca) as no_cert, pytest.raises(PlanError) as error:
                no_cert.plan(table_scene(), timeout=5)
            assert error.value.code == "UNAVAILABLE"


def _context(ca: str):
    return ssl_context(ca)


# Graceful shutdown ----------------------------------------------------------------------
def test_sigterm_drains_then_finishes_in_flight_plans(tmp_path, slow_cloud) -> None:
    server = LocalServer(
        tmp_path / "serve.log",
        extra_args=[
            "--max-in-flight",
            "4",
            "--drain-delay-s",
            "1.5",
            "--shutdown-grace-s",
            "240",
            # Two slow plans share the cores; the REST timeout must not end one before the drain is seen.
            "--request-timeout-s",
            "240",
            "--log-level",
            "info",
            *BIG_LIMITS,
        ],
        ready_timeout_s=READY_TIMEOUT_S,
    ).start()
    results: dict[str, object] = {}
    workers = [
        planning_thread(lambda: RestClient(server.http_url, timeout=240), slow_cloud, DRAIN_PLAN, results, "rest"),
        planning_thread(lambda: GrpcClient(server.grpc_target, timeout=240), slow_cloud, DRAIN_PLAN, results, "grpc"),
    ]
    try:
        for worker in workers:
            worker.start()
        wait_for(lambda: in_flight(server.http_url) == 2, what="both slow plans to start")
        assert server.process is not None
        server.process.send_signal(signal.SIGTERM)
        # Draining: still answering, but not ready.
        wait_for(
            lambda: httpx.get(f"{server.http_url}/readyz", timeout=2).status_code == 503, timeout_s=5, what="readyz 503"
        )
        assert httpx.get(f"{server.http_url}/readyz", timeout=2).json() == {"status": "draining"}
        with GrpcClient(server.grpc_target) as client:
            assert client.health("") == "NOT_SERVING"
        # After the drain delay: no new connections, no new RPCs.
        time.sleep(2.0)
        with pytest.raises(httpx.ConnectError):
            httpx.get(f"{server.http_url}/healthz", timeout=2)
        with GrpcClient(server.grpc_target) as client, pytest.raises(PlanError) as error:
            client.plan(table_scene(), timeout=3)
        assert error.value.code == "UNAVAILABLE"
        assert server.process.poll() is None, "exited before its in-flight plans were done"
        for worker in workers:
            worker.join(240)
        for transport in ("rest", "grpc"):
            assert isinstance(results.get(transport), dict), f"{transport}: {results.get(transport)!r}"
            assert results[transport]["grasps"]  # type: ignore[index]
        assert server.process.wait(timeout=30) == 0
        log = server.log()
        assert '"draining: readiness off"' in log.replace("'", '"') or "draining" in log
    finally:
        server.stop()


def test_a_plan_outliving_the_shutdown_grace_gets_503_shutting_down_not_a_500(tmp_path, slow_cloud) -> None:
    # A SLOW plan takes well over the 2 s grace (this test 13.0 s with --durations, 2-core VM).
    server = LocalServer(
        tmp_path / "serve.log",
        extra_args=["--drain-delay-s", "0", "--shutdown-grace-s", "2", "--request-timeout-s", "240", *BIG_LIMITS],
        ready_timeout_s=READY_TIMEOUT_S,
    ).start()
    results: dict[str, object] = {}
    worker = planning_thread(lambda: RestClient(server.http_url, timeout=120), slow_cloud, SLOW, results, "rest")
    try:
        worker.start()
        wait_for(lambda: in_flight(server.http_url) == 1, what="the slow plan to start")
        assert server.process is not None
        started = time.monotonic()
        server.process.send_signal(signal.SIGTERM)
        worker.join(60)
        error = results.get("rest")
        assert isinstance(error, PlanError), f"{error!r}"
        assert error.http_status == 503 and error.code == "UNAVAILABLE", error
        assert "shutting down" in error.message and "retry elsewhere" in error.message, error.message
        assert time.monotonic() - started < 10  # answered at the grace, not when the plan would have ended
        assert server.process.wait(timeout=60) == 0
    finally:
        server.stop()


# Settings from flags and environment ----------------------------------------------------
def test_operational_settings_from_env_and_flags(tmp_path) -> None:
    keys_file = tmp_path / "keys"
    keys_file.write_text("# comment\nfile-key\n\n")
    environ = {
        "GRASPD_MAX_IN_FLIGHT": "3",
        "GRASPD_REQUEST_TIMEOUT_S": "2.5",
        "GRASPD_DRAIN_DELAY_S": "4",
        "GRASPD_SHUTDOWN_GRACE_S": "9",
        "GRASPD_API_KEYS": "a, b",
        "GRASPD_API_KEYS_FILE": str(keys_file),
        "GRASPD_LOG_FORMAT": "TEXT",
        "GRASPD_RETRY_AFTER_S": "5",
    }
    parser = argparse.ArgumentParser()
    add_arguments(parser)
    settings = settings_from(parser.parse_args(["--max-in-flight", "6"]), environ)
    assert settings.max_in_flight == 6  # the flag wins over the environment
    assert (settings.request_timeout_s, settings.drain_delay_s, settings.shutdown_grace_s, settings.retry_after_s) == (
        2.5,
        4.0,
        9.0,
        5,
    )
    assert settings.api_keys == ("a", "b", "file-key") and settings.log_format == "text"
    assert settings.grpc_threads == 10 and not settings.tls
    assert "file-key" not in repr(settings) and "3 keys" in repr(settings)
    assert Settings().max_in_flight == (os.cpu_count() or 1)
    for env, message in (
        ({"GRASPD_MAX_IN_FLIGHT": "0"}, "max_in_flight must be >= 1"),
        ({"GRASPD_REQUEST_TIMEOUT_S": "soon"}, "GRASPD_REQUEST_TIMEOUT_S: cannot read 'soon' as float"),
        ({"GRASPD_TLS_CERT_FILE": str(keys_file)}, "tls_cert_file and tls_key_file go together"),
        ({"GRASPD_TLS_CERT_FILE": "/nope.pem", "GRASPD_TLS_KEY_FILE": "/nope.key"}, "tls_cert_file: no such file"),
        ({"GRASPD_TLS_CLIENT_CA_FILE": str(keys_file)}, "needs tls_cert_file"),
        ({"GRASPD_LOG_FORMAT": "xml"}, "log_format must be"),
        ({"GRASPD_API_KEYS_FILE": "/no/such/keys"}, "api_keys_file: cannot read"),
    ):
        with pytest.raises(ValueError, match=re.escape(message)):
            settings_from(None, env)


def test_serve_refuses_bad_settings_with_a_message(tmp_path) -> None:
    result = subprocess.run(
        [*graspd_command(), "serve", "--max-in-flight", "0"],
        capture_output=True,
        text=True,
        timeout=60,
        env={**os.environ, "GRASPD_HTTP_PORT": "0", "GRASPD_GRPC_PORT": "0"},
    )
    assert result.returncode == 2 and "max_in_flight must be >= 1" in result.stderr and "Traceback" not in result.stderr
