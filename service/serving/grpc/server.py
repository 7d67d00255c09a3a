"""gRPC transport: ``graspd.v1.GraspPlanner`` plus the standard health and reflection services.

Thin: decode (``service.serving.wire``) -> ``Planner.plan`` -> encode. Domain
errors become status codes through ``service.serving.status.status_for``; the status
message names the field and the limit, never a stack trace. Health
(``grpc.health.v1.Health``) reports NOT_SERVING until the warm-up plan is done,
then SERVING, for both ``""`` and ``graspd.v1.GraspPlanner``. Reflection lets
``grpcurl -plaintext HOST:PORT list`` work without the proto file.

Operations: a request id comes from the ``x-request-id`` metadata (or is made)
and goes back in the initial and trailing metadata; a plan whose deadline has
passed is not started (DEADLINE_EXCEEDED); more than ``max_in_flight`` plans
answer RESOURCE_EXHAUSTED at once; with API keys configured ``Plan`` needs
``x-api-key`` or ``authorization: Bearer`` metadata (health and reflection stay
open); TLS / mutual TLS from the settings' certificate files. The request bytes
are parsed inside the handler, so bytes that are not a ``PlanRequest`` answer
INVALID_ARGUMENT, not INTERNAL.
"""

from __future__ import annotations

import logging
import threading
import time
from concurrent import futures
from dataclasses import dataclass
from pathlib import Path

import grpc
from google.protobuf.message import DecodeError
from grpc_health.v1 import health, health_pb2, health_pb2_grpc
from grpc_reflection.v1alpha import reflection

from service.core.errors import DeadlineExceeded, GraspdError, InvalidArgument
from service.proto import graspd_pb2, graspd_pb2_grpc
from service.serving.auth import check_api_key
from service.serving.dataplane import Planner
from service.serving.logs import REQUEST_ID_HEADER, request_id_from, request_id_var
from service.serving.settings import Settings
from service.serving.status import status_for, status_name
from service.serving.wire import plan_to_response, request_to_domain

log = logging.getLogger("graspd.grpc")
access = logging.getLogger("graspd.access")
SERVICE_NAME = graspd_pb2.DESCRIPTOR.services_by_name["GraspPlanner"].full_name  # "graspd.v1.GraspPlanner"
TRANSPORT = "grpc"


def parse_request(data: bytes | graspd_pb2.PlanRequest) -> graspd_pb2.PlanRequest:
    if isinstance(data, graspd_pb2.PlanRequest):
        return data
    try:
        return graspd_pb2.PlanRequest.FromString(data)
    except (DecodeError, ValueError, RuntimeError) as exc:
        raise InvalidArgument(
            "request", f"the message is not a valid graspd.v1.PlanRequest ({type(exc).__name__})"
        ) from None


class GraspPlannerServicer(graspd_pb2_grpc.GraspPlannerServicer):
    def __init__(self, planner: Planner, api_keys: tuple[str, ...] = ()) -> None:
        self.planner = planner
        self.metrics = planner.metrics  # the planner's: both transports count into one registry
        self.api_keys = api_keys

    def Plan(self, request: bytes | graspd_pb2.PlanRequest, context: grpc.ServicerContext) -> graspd_pb2.PlanResponse:  # noqa: N802 (gRPC name)
        start = time.perf_counter()
        metadata = {
            key.lower(): value for key, value in (context.invocation_metadata() or ()) if isinstance(value, str)
        }
        request_id = request_id_from(metadata.get(REQUEST_ID_HEADER))
        token = request_id_var.set(request_id)
        context.send_initial_metadata(((REQUEST_ID_HEADER, request_id),))
        context.set_trailing_metadata(((REQUEST_ID_HEADER, request_id),))
        remaining = context.time_remaining()
        deadline = time.monotonic() + remaining if remaining is not None else None
        status = "OK"
        try:
            check_api_key(metadata, self.api_keys)
            points, rgb, options = request_to_domain(parse_request(request))
            result = self.planner.plan(points, options, deadline=deadline, rgb=rgb)
            if deadline is not None and time.monotonic() > deadline:
                raise DeadlineExceeded("", "the deadline passed while the plan ran; the answer was dropped")
            response = plan_to_response(result)
        except GraspdError as exc:
            status = status_name(exc)
            self.metrics.observe_request(TRANSPORT, status, time.perf_counter() - start, type(exc).__name__)
            context.set_code(status_for(exc).grpc_code)
            context.set_details(exc.detail)
            return graspd_pb2.PlanResponse()
        except Exception:
            status = "INTERNAL"
            log.exception("Plan failed")
            self.metrics.observe_request(TRANSPORT, "INTERNAL", time.perf_counter() - start, "Internal")
            context.set_code(grpc.StatusCode.INTERNAL)
            context.set_details("internal error (logged on the server)")
            return graspd_pb2.PlanResponse()
        finally:
            access.info(
                "Plan %s",
                status,
                extra={
                    "transport": TRANSPORT,
                    "method": "graspd.v1.GraspPlanner/Plan",
                    "status": status,
                    "duration_ms": round((time.perf_counter() - start) * 1e3, 2),
                    "client": context.peer(),
                },
            )
            request_id_var.reset(token)
        self.metrics.observe_request(TRANSPORT, "OK", time.perf_counter() - start)
        return response


def _add_planner(servicer: GraspPlannerServicer, server: grpc.Server) -> None:
    """Like ``add_GraspPlannerServicer_to_server``, but ``Plan`` gets raw bytes (parsed in the handler)."""
    handler: grpc.RpcMethodHandler[bytes, graspd_pb2.PlanResponse] = grpc.unary_unary_rpc_method_handler(
        servicer.Plan, request_deserializer=None, response_serializer=graspd_pb2.PlanResponse.SerializeToString
    )
    server.add_generic_rpc_handlers((grpc.method_handlers_generic_handler(SERVICE_NAME, {"Plan": handler}),))


def server_credentials(settings: Settings) -> grpc.ServerCredentials | None:
    """TLS from the settings' PEM files (mutual TLS with a client CA); None = plaintext."""
    if settings.tls_cert_file is None or settings.tls_key_file is None:  # Settings allows only both or neither
        return None
    key = Path(settings.tls_key_file).read_bytes()
    cert = Path(settings.tls_cert_file).read_bytes()
    ca = Path(settings.tls_client_ca_file).read_bytes() if settings.tls_client_ca_file else None
    return grpc.ssl_server_credentials([(key, cert)], root_certificates=ca, require_client_auth=ca is not None)


@dataclass(frozen=True)
class GrpcServer:
    """A built gRPC server: the ``grpc.Server``, the port it bound and its health service.

    The health service is kept here because a graceful stop turns it NOT_SERVING
    before the listener closes, so a balancer stops sending new RPCs first.
    """

    server: grpc.Server
    port: int
    health: health.HealthServicer

    def start(self) -> None:
        self.server.start()

    def enter_graceful_shutdown(self) -> None:
        """Health NOT_SERVING from now on (and it stays so): the first step of a stop."""
        self.health.enter_graceful_shutdown()

    def stop(self, grace_s: float) -> threading.Event:
        """Refuse new RPCs at once; running ones get ``grace_s``. The event is set when all are done."""
        return self.server.stop(grace_s)

    def shutdown(self, grace_s: float = 5.0) -> None:
        """Health NOT_SERVING, then stop, and wait (at most ``grace_s`` + 1 s) for the running RPCs."""
        self.enter_graceful_shutdown()
        self.stop(grace_s).wait(grace_s + 1)


def create_grpc_server(settings: Settings, planner: Planner) -> GrpcServer:
    """Build (not start) the server bound to ``settings.host:settings.grpc_port`` around ``planner``.

    ``GrpcServer.port`` is the bound port (useful with port 0). Health answers
    NOT_SERVING until ``planner`` is ready: ``planner.start_warm_up()`` after
    ``start()`` (``graspd serve`` does this once for both transports).
    """
    server = grpc.server(
        futures.ThreadPoolExecutor(max_workers=settings.grpc_threads, thread_name_prefix="graspd-grpc"),
        options=[
            ("grpc.max_receive_message_length", settings.grpc_max_message_bytes),
            ("grpc.max_send_message_length", max(settings.grpc_max_message_bytes, 64 * 1024 * 1024)),
        ],
        # A hard cap on RPCs admitted at all (grpc-core answers RESOURCE_EXHAUSTED beyond it): no unbounded queue.
        maximum_concurrent_rpcs=settings.grpc_threads * 4,
    )
    _add_planner(GraspPlannerServicer(planner, settings.api_keys), server)

    health_servicer = health.HealthServicer(experimental_non_blocking=True)
    for name in ("", SERVICE_NAME):
        health_servicer.set(name, health_pb2.HealthCheckResponse.NOT_SERVING)
    health_pb2_grpc.add_HealthServicer_to_server(health_servicer, server)

    def on_ready() -> None:
        status = health_pb2.HealthCheckResponse.SERVING if planner.ready else health_pb2.HealthCheckResponse.NOT_SERVING
        for name in ("", SERVICE_NAME):
            health_servicer.set(name, status)

    planner.add_ready_listener(on_ready)

    reflection.enable_server_reflection(
        (SERVICE_NAME, health_pb2.DESCRIPTOR.services_by_name["Health"].full_name, reflection.SERVICE_NAME), server
    )
    host = settings.host
    address = f"[{host}]:{settings.grpc_port}" if ":" in host else f"{host}:{settings.grpc_port}"
    credentials = server_credentials(settings)
    port = (
        server.add_secure_port(address, credentials) if credentials is not None else server.add_insecure_port(address)
    )
    if port == 0:
        raise OSError(f"gRPC: cannot bind {address}")
    return GrpcServer(server=server, port=port, health=health_servicer)
