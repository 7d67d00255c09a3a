"""Client retries (``client.graspd_client.RetryPolicy``) against a real ``graspd serve`` on loopback.

A replica with ``--max-in-flight 1`` busy with one slow plan refuses the next one (HTTP 429 +
``Retry-After`` / ``RESOURCE_EXHAUSTED`` "retry after N s"); a client with a retry policy waits and
gets its plan once the slot is free, never past its timeout; a refusal for a request over a limit,
and failures without a retry policy, are raised at once.
"""

from __future__ import annotations

import contextlib
import re
import signal
import socket
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from loopback import SLOW_PLAN, table_scene

from client.balancer import NativeBalancer
from client.graspd_client import GrpcClient, PlanError, RestClient, RetryPolicy
from client.local_server import LocalServer
from service.scenes import synthetic

RETRY_AFTER_S = 1
SLOW = SLOW_PLAN
MAX_POINTS = 400_000


@pytest.fixture(scope="module")
def busy_able(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    server = LocalServer(
        tmp_path_factory.mktemp("retries") / "serve.log",
        extra_args=[
            "--max-in-flight",
            "1",
            "--retry-after-s",
            str(RETRY_AFTER_S),
            "--max-points",
            str(MAX_POINTS),
            "--max-body-bytes",
            str(8 << 20),
            "--log-level",
            "warning",
        ],
    ).start()
    try:
        yield server
    finally:
        server.stop()


@pytest.fixture(scope="module")
def slow_cloud() -> np.ndarray:
    return synthetic.render_point_cloud(synthetic.standard_scene(0)).points_world.astype("<f4")


def _metric(url: str, name: str) -> float:
    text = httpx.get(f"{url}/metrics", timeout=5).text
    found = re.search(rf"^{name} (\S+)$", text, re.M)
    assert found is not None, f"{name} is missing from /metrics"
    return float(found.group(1))


def _wait_in_flight(url: str, count: int, timeout_s: float = 60.0) -> None:
    deadline = time.monotonic() + timeout_s
    while _metric(url, "graspd_plans_in_flight") != count:
        assert time.monotonic() < deadline, f"timed out waiting for {count} plans in flight"
        time.sleep(0.05)


class SlowPlan:
    """One slow plan in a thread, holding the replica's only slot while the test runs."""

    def __init__(self, server: LocalServer, cloud: np.ndarray) -> None:
        self.server, self.cloud = server, cloud
        self.result: dict = {}
        self.thread = threading.Thread(target=self._run)

    def _run(self) -> None:
        with GrpcClient(self.server.grpc_target, timeout=120) as client:
            self.result = client.plan(self.cloud, SLOW)

    def __enter__(self) -> SlowPlan:
        _wait_in_flight(self.server.http_url, 0)
        self.thread.start()
        _wait_in_flight(self.server.http_url, 1)
        return self

    def __exit__(self, *exc_info: object) -> None:
        self.thread.join(120)
        assert self.result.get("grasps"), "the slow plan did not finish"


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_a_refused_plan_is_retried_after_retry_after_until_the_slot_is_free(busy_able, slow_cloud, transport) -> None:
    client = (
        GrpcClient(busy_able.grpc_target, timeout=90, retry=RetryPolicy(max_attempts=200, seed=0))
        if transport == "grpc"
        else RestClient(busy_able.http_url, timeout=90, retry=RetryPolicy(max_attempts=200, seed=0))
    )
    refused_before = _metric(busy_able.http_url, "graspd_overloaded_total")
    with client, SlowPlan(busy_able, slow_cloud):
        start = time.monotonic()
        response = client.plan(table_scene())
        elapsed = time.monotonic() - start
    assert response["grasps"]
    refused = _metric(busy_able.http_url, "graspd_overloaded_total") - refused_before
    assert refused >= 1, "the first try was not refused: the test proves nothing"
    # Each refusal was followed by at least Retry-After: the tries were spaced, not hammered.
    assert elapsed >= refused * RETRY_AFTER_S - 0.05, (elapsed, refused)


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_retries_stop_at_the_timeout_with_the_last_refusal(busy_able, slow_cloud, transport) -> None:
    timeout_s = 2.5
    client = (
        GrpcClient(busy_able.grpc_target, timeout=timeout_s, retry=RetryPolicy(seed=1))
        if transport == "grpc"
        else RestClient(busy_able.http_url, timeout=timeout_s, retry=RetryPolicy(seed=1))
    )
    refused_before = _metric(busy_able.http_url, "graspd_overloaded_total")
    with client, SlowPlan(busy_able, slow_cloud):
        start = time.monotonic()
        with pytest.raises(PlanError) as error:
            client.plan(table_scene())
        elapsed = time.monotonic() - start
    assert error.value.code == "RESOURCE_EXHAUSTED" and error.value.retry_after_s == RETRY_AFTER_S
    assert "in flight" in error.value.message
    assert RETRY_AFTER_S <= elapsed <= timeout_s + 0.5, elapsed  # retried, and gave up within the timeout
    assert _metric(busy_able.http_url, "graspd_overloaded_total") - refused_before >= 2


def test_without_a_retry_policy_the_refusal_is_raised_at_once(busy_able, slow_cloud) -> None:
    with GrpcClient(busy_able.grpc_target) as client, SlowPlan(busy_able, slow_cloud):
        start = time.monotonic()
        with pytest.raises(PlanError) as error:
            client.plan(table_scene())
        assert time.monotonic() - start < RETRY_AFTER_S
    assert error.value.code == "RESOURCE_EXHAUSTED" and error.value.retry_after_s == RETRY_AFTER_S


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_a_request_over_a_limit_is_not_retried(busy_able, transport) -> None:
    too_many = np.zeros((MAX_POINTS + 1, 3), dtype="<f4")
    client = (
        GrpcClient(busy_able.grpc_target, timeout=30, retry=RetryPolicy())
        if transport == "grpc"
        else RestClient(busy_able.http_url, timeout=30, retry=RetryPolicy())
    )
    with client:
        start = time.monotonic()
        with pytest.raises(PlanError) as error:
            client.plan(too_many)
        assert time.monotonic() - start < RETRY_AFTER_S
    assert error.value.retry_after_s is None
    assert error.value.code in ("RESOURCE_EXHAUSTED", "INVALID_ARGUMENT") and "limit" in error.value.message


def _unused_port() -> int:
    with socket.socket() as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


@pytest.mark.parametrize("transport", ["grpc", "rest"])
def test_a_refused_connection_is_retried_until_the_timeout(transport) -> None:
    port = _unused_port()
    timeout_s = 1.5
    client = (
        GrpcClient(f"127.0.0.1:{port}", timeout=timeout_s, retry=RetryPolicy(seed=2))
        if transport == "grpc"
        else RestClient(f"http://127.0.0.1:{port}", timeout=timeout_s, retry=RetryPolicy(seed=2))
    )
    with client:
        start = time.monotonic()
        with pytest.raises(PlanError) as error:
            client.plan(table_scene())
        elapsed = time.monotonic() - start
    assert error.value.code in ("UNAVAILABLE", "DEADLINE_EXCEEDED")
    assert 0.5 <= elapsed <= timeout_s + 0.5, elapsed  # kept trying (a single try fails in milliseconds)


@contextlib.contextmanager
def _two_replicas_behind_nginx(folder: Path) -> Iterator[tuple[NativeBalancer, list[LocalServer]]]:
    args = ["--max-points", str(MAX_POINTS), "--max-body-bytes", str(8 << 20), "--log-level", "warning"]
    replicas: list[LocalServer] = []
    try:
        for i in range(2):
            replicas.append(LocalServer(folder / f"graspd-{i}.log", extra_args=args).start())
        with NativeBalancer(
            folder / "nginx",
            rest=[r.http_url.removeprefix("http://") for r in replicas],
            grpc=[r.grpc_target for r in replicas],
        ) as balancer:
            yield balancer, replicas
    finally:
        for replica in replicas:
            replica.stop()


def _kill_mid_plan(folder: Path, cloud: np.ndarray, retry: RetryPolicy | None) -> dict:
    """A slow gRPC plan through nginx; SIGKILL the replica running it; what the client got."""
    outcome: dict = {}
    with _two_replicas_behind_nginx(folder) as (balancer, replicas):

        def plan() -> None:
            with GrpcClient(balancer.grpc_target, timeout=120, retry=retry) as client:
                try:
                    outcome["grasps"] = len(client.plan(cloud, SLOW)["grasps"])
                except PlanError as error:
                    outcome["error"] = error

        worker = threading.Thread(target=plan)
        worker.start()
        deadline = time.monotonic() + 60
        busy: list[LocalServer] = []
        while not busy:
            assert time.monotonic() < deadline, "the slow plan did not start"
            busy = [r for r in replicas if _metric(r.http_url, "graspd_plans_in_flight") == 1]
            time.sleep(0.05)
        busy[0].process.send_signal(signal.SIGKILL)  # type: ignore[union-attr]
        worker.join(120)
    return outcome


def test_a_grpc_plan_whose_replica_dies_mid_plan_behind_nginx_is_retried(tmp_path, slow_cloud) -> None:
    """nginx retries a REST plan whose replica died on the other one, but not a gRPC plan: graspd sends
    its response headers when the call starts, so nginx can only reset the stream (INTERNAL,
    RST_STREAM); the client's retry then gets the plan from the survivor."""
    without = _kill_mid_plan(tmp_path / "without", slow_cloud, None)
    error = without.get("error")
    assert isinstance(error, PlanError) and error.code == "INTERNAL" and "RST_STREAM" in error.message, without
    with_retry = _kill_mid_plan(tmp_path / "with", slow_cloud, RetryPolicy(seed=4))
    assert with_retry.get("grasps"), with_retry


def test_retry_policy_classifies_and_spaces_the_retries() -> None:
    policy = RetryPolicy(backoff_s=0.1, max_backoff_s=0.4, seed=3)
    full = PlanError("RESOURCE_EXHAUSTED", "2 plans are already in flight ...", retry_after_s=1.0)
    over_limit = PlanError("RESOURCE_EXHAUSTED", "cloud.points: 5 points is more than the limit of 4")
    assert policy.retryable(full) and not policy.retryable(over_limit)
    assert policy.retryable(PlanError("UNKNOWN", "<html>502</html>", http_status=502))
    assert policy.retryable(PlanError("UNAVAILABLE", "connection refused"))
    reset = "Stream removed (RST_STREAM (Received RST_STREAM with error code 2))"
    assert policy.retryable(PlanError("INTERNAL", reset))
    assert not policy.retryable(PlanError("INTERNAL", "the server failed"))
    assert not policy.retryable(PlanError("INVALID_ARGUMENT", "cloud.points: empty"))
    assert not policy.retryable(PlanError("DEADLINE_EXCEEDED", "deadline"))
    delays = [policy.delay_s(retry, full) for retry in range(8) for _ in range(20)]
    assert all(1.0 <= d <= 1.4 for d in delays) and len(set(delays)) > 100  # Retry-After + jitter, capped
    assert all(0.0 <= policy.delay_s(0, PlanError("UNAVAILABLE", "")) <= 0.1 for _ in range(50))
    with pytest.raises(ValueError, match="max_attempts"):
        RetryPolicy(max_attempts=0)
