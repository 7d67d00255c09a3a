"""gRPC transport: ``graspd.v1.GraspPlanner`` plus the standard health and reflection services.

Thin: decode (``service.proto_convert``) -> ``Planner.plan`` -> encode. Domain
errors become status codes through ``service.errors.status_for``; the status
message names the field and the limit, never a stack trace. Health
(``grpc.health.v1.Health``) reports NOT_SERVING until the warm-up plan is done,
then SERVING, for both ``""`` and ``graspd.v1.GraspPlanner``. Reflection lets
``grpcurl -plaintext HOST:PORT list`` work without the proto file.
"""

from __future__ import annotations

import logging
import time
from concurrent import futures

import grpc
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from service.dataplane import Planner, status_name
from service.errors import GraspdError, status_for
from service.metrics import Metrics
from service.proto import graspd_pb2, graspd_pb2_grpc
from service.proto_convert import plan_to_response, request_to_domain
from service.settings import Settings

log = logging.getLogger("graspd.grpc")
SERVICE_NAME = graspd_pb2.DESCRIPTOR.services_by_name["GraspPlanner"].full_name  # "graspd.v1.GraspPlanner"
TRANSPORT = "grpc"


class GraspPlannerServicer(graspd_pb2_grpc.GraspPlannerServicer):
    def __init__(self, planner: Planner, metrics: Metrics) -> None:
        self.planner = planner
        self.metrics = metrics

    def Plan(self, request: graspd_pb2.PlanRequest, context: grpc.ServicerContext) -> graspd_pb2.PlanResponse:  # noqa: N802 (gRPC name)
        start = time.perf_counter()
        try:
            points, _rgb, options = request_to_domain(request)
            response = plan_to_response(self.planner.plan(points, options))
        except GraspdError as exc:
            self.metrics.observe_request(TRANSPORT, status_name(exc), time.perf_counter() - start, type(exc).__name__)
            context.set_code(status_for(exc).grpc_code)
            context.set_details(exc.detail)
            return graspd_pb2.PlanResponse()
        except Exception:
            log.exception("Plan failed")
            self.metrics.observe_request(TRANSPORT, "INTERNAL", time.perf_counter() - start, "Internal")
            context.set_code(grpc.StatusCode.INTERNAL)
            context.set_details("internal error (logged on the server)")
            return graspd_pb2.PlanResponse()
        self.metrics.observe_request(TRANSPORT, "OK", time.perf_counter() - start)
        return response


def create_grpc_server(
    settings: Settings,
    planner: Planner | None = None,
    metrics: Metrics | None = None,
) -> tuple[grpc.Server, int]:
    """Build (not start) the server bound to ``settings.host:settings.grpc_port``.

    Returns ``(server, port)``; port is the bound one (useful with port 0). When
    no ``planner`` is given one is made and ``server.start()`` should be followed
    by ``planner.start_warm_up()`` (``graspd serve`` does this for both transports).
    """
    metrics = metrics or Metrics()
    planner = planner or Planner(settings.limits, metrics)
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=settings.grpc_workers, thread_name_prefix="graspd-grpc"),
        options=[
            ("grpc.max_receive_message_length", settings.grpc_max_message_bytes),
            ("grpc.max_send_message_length", max(settings.grpc_max_message_bytes, 64 * 1024 * 1024)),
        ],
    )
    graspd_pb2_grpc.add_GraspPlannerServicer_to_server(GraspPlannerServicer(planner, metrics), server)

    health_servicer = health.HealthServicer(experimental_non_blocking=True)
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.NOT_SERVING)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)

    def on_ready() -> None:
        for name in ("", SERVICE_NAME):
            health_servicer.set(name, health_pb2.HealthCheckResponse.SERVING)

    planner.add_ready_listener(on_ready)
    server.health_servicer = health_servicer  # type: ignore[attr-defined]  (for graceful shutdown)
    server.planner = planner  # type: ignore[attr-defined]

    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME), server
    )
    host = settings.host
    address = f"[{host}]:{settings.grpc_port}" if ":" in host else f"{host}:{settings.grpc_port}"
    port = server.add_insecure_port(address)
    if port == 0:
        raise OSError(f"gRPC: cannot bind {address}")
    return server, port


def stop_grpc_server(server: grpc.Server, grace_s: float = 5.0) -> None:
    health_servicer = getattr(server, "health_servicer", None)
    if health_servicer is not None:
        health_servicer.enter_graceful_shutdown()
    server.stop(grace_s).wait(grace_s + 1)
