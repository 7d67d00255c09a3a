"""The factories in process: readiness gating before warm-up, one shared planner and metrics registry."""

from __future__ import annotations

import base64
from collections.abc import Iterator

import grpc
import pytest
from fastapi import FastAPI
from fastapi.testclient import TestClient
from grpc_health.v1 import health_pb2, health_pb2_grpc
from loopback import table_scene

from service.proto import graspd_pb2, graspd_pb2_grpc
from service.serving.dataplane import Planner
from service.serving.grpc.server import create_grpc_server
from service.serving.metrics import Metrics
from service.serving.rest.app import create_app
from service.serving.settings import Settings

Stack = tuple[FastAPI, Planner, Metrics, str]


@pytest.fixture()
def stack() -> Iterator[Stack]:
    """What ``graspd serve`` builds, in process: one planner (and metrics registry) behind both transports."""
    settings = Settings(host="127.0.0.1", http_port=0, grpc_port=0, max_points=50_000, max_body_bytes=4 << 20)
    planner = Planner.from_settings(settings, Metrics())
    app = create_app(settings, planner)
    grpc_server = create_grpc_server(settings, planner)
    grpc_server.start()
    try:
        yield app, planner, planner.metrics, f"127.0.0.1:{grpc_server.port}"
    finally:
        grpc_server.shutdown(grace_s=0.5)


def _health(target: str) -> int:
    with grpc.insecure_channel(target) as channel:
        return (
            health_pb2_grpc.HealthStub(channel)
            .Check(health_pb2.HealthCheckRequest(service="graspd.v1.GraspPlanner"), timeout=5)
            .status
        )


def test_not_ready_until_warm_up_then_both_transports_serve(stack: Stack) -> None:
    app, planner, metrics, target = stack
    points = table_scene()
    body = {"cloud": {"points": base64.b64encode(points.tobytes()).decode()}}
    rest = TestClient(app)  # not entered: no lifespan, so no warm-up yet
    assert rest.get("/healthz").status_code == 200
    assert rest.get("/readyz").status_code == 503
    response = rest.post("/v1/plan", json=body)
    assert response.status_code == 503 and response.json()["code"] == "UNAVAILABLE"
    assert _health(target) == health_pb2.HealthCheckResponse.NOT_SERVING
    with grpc.insecure_channel(target) as channel, pytest.raises(grpc.RpcError) as error:
        graspd_pb2_grpc.GraspPlannerStub(channel).Plan(
            graspd_pb2.PlanRequest(cloud=graspd_pb2.PointCloud(points=points.tobytes())), timeout=10
        )
    assert error.value.code() == grpc.StatusCode.UNAVAILABLE

    planner.warm_up()
    assert rest.get("/readyz").status_code == 200
    assert _health(target) == health_pb2.HealthCheckResponse.SERVING
    assert rest.post("/v1/plan", json=body).status_code == 200
    with grpc.insecure_channel(target) as channel:
        reply = graspd_pb2_grpc.GraspPlannerStub(channel).Plan(
            graspd_pb2.PlanRequest(cloud=graspd_pb2.PointCloud(points=points.tobytes())), timeout=30
        )
    assert len(reply.objects) >= 1

    text = rest.get("/metrics").text  # one registry for both transports
    assert 'graspd_requests_total{status="OK",transport="rest"} 1.0' in text
    assert 'graspd_requests_total{status="OK",transport="grpc"} 1.0' in text
    assert 'graspd_requests_total{status="UNAVAILABLE",transport="grpc"} 1.0' in text


def test_lifespan_starts_the_warm_up(stack: Stack) -> None:
    app, planner, _, target = stack
    with TestClient(app) as rest:
        assert planner.wait_ready(30)
        assert rest.get("/readyz").json() == {"status": "ready"}
    assert _health(target) == health_pb2.HealthCheckResponse.SERVING


def test_grpc_server_graceful_stop_turns_health_off_first() -> None:
    settings = Settings(host="127.0.0.1", http_port=0, grpc_port=0)
    planner = Planner.from_settings(settings, Metrics())
    assert (planner.limits, planner.max_in_flight, planner.retry_after_s) == (
        settings.limits,
        settings.max_in_flight,
        settings.retry_after_s,
    )
    grpc_server = create_grpc_server(settings, planner)
    assert grpc_server.port > 0
    grpc_server.start()
    try:
        planner.warm_up()
        target = f"127.0.0.1:{grpc_server.port}"
        assert _health(target) == health_pb2.HealthCheckResponse.SERVING
        grpc_server.enter_graceful_shutdown()  # still listening, but a balancer now sends nothing new
        assert _health(target) == health_pb2.HealthCheckResponse.NOT_SERVING
        assert grpc_server.stop(0.5).wait(5)
        with pytest.raises(grpc.RpcError):
            _health(target)
    finally:
        grpc_server.shutdown(grace_s=0.5)
