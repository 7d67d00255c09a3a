"""Prometheus metrics: one registry (not the global default), shared by both transports.

- ``graspd_requests_total{transport, status}``: plan requests; ``status`` is the
  gRPC-style code name for both transports (OK, INVALID_ARGUMENT,
  RESOURCE_EXHAUSTED, UNAVAILABLE, INTERNAL), so the two read the same.
- ``graspd_errors_total{transport, error}``: failed plan requests by error class.
- ``graspd_request_latency_seconds{transport}``: plan request latency, decode to encode.
- ``graspd_stage_latency_seconds{stage}``: per pipeline stage, from ``Plan.timings_ms``.
- ``graspd_grasps_returned``: grasps per successful plan.
- ``graspd_objects_declined_total{code}``: objects a plan gave no grasp, by
  ``SceneObject.decline_code`` (WIDER_THAN_OPENING, BELOW_MIN_P_SUCCESS, NO_CANDIDATE,
  OUT_OF_REACH):
  a rise in one says the cell's objects or the threshold need a look.
- ``graspd_ready``: 1 once warmed up, 0 again while draining.
- ``graspd_plans_in_flight``: plans running now (at most ``max_in_flight``).
- ``graspd_overloaded_total``: plans refused because ``max_in_flight`` were running.
"""

from __future__ import annotations

from collections.abc import Iterable

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from prometheus_client.exposition import CONTENT_TYPE_LATEST

LATENCY_BUCKETS = (0.001, 0.0025, 0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1.0, 2.5, 5.0, 10.0, 30.0)


class Metrics:
    content_type = CONTENT_TYPE_LATEST

    def __init__(self) -> None:
        self.registry = CollectorRegistry(auto_describe=True)
        self.requests = Counter(
            "graspd_requests", "Plan requests by transport and status", ("transport", "status"), registry=self.registry
        )
        self.errors = Counter(
            "graspd_errors", "Failed plan requests by error class", ("transport", "error"), registry=self.registry
        )
        self.request_latency = Histogram(
            "graspd_request_latency_seconds",
            "Plan request latency, decode to encode",
            ("transport",),
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.stage_latency = Histogram(
            "graspd_stage_latency_seconds",
            "Pipeline stage latency (Plan.timings_ms)",
            ("stage",),
            buckets=LATENCY_BUCKETS,
            registry=self.registry,
        )
        self.grasps_returned = Histogram(
            "graspd_grasps_returned",
            "Grasps per successful plan",
            buckets=(0, 1, 2, 5, 10, 20, 50, 100, 1000),
            registry=self.registry,
        )
        self.objects_declined = Counter(
            "graspd_objects_declined",
            "Objects a plan gave no grasp, by decline code",
            ("code",),
            registry=self.registry,
        )
        self.ready = Gauge("graspd_ready", "1 once the pipeline is warmed up, 0 while draining", registry=self.registry)
        self.in_flight = Gauge("graspd_plans_in_flight", "Plans running now", registry=self.registry)
        self.overloaded = Counter(
            "graspd_overloaded", "Plans refused: max_in_flight already running", registry=self.registry
        )

    def observe_request(self, transport: str, status: str, seconds: float, error: str | None = None) -> None:
        self.requests.labels(transport=transport, status=status).inc()
        self.request_latency.labels(transport=transport).observe(seconds)
        if error is not None:
            self.errors.labels(transport=transport, error=error).inc()

    def observe_plan(self, timings_ms: dict[str, float], grasps: int, decline_codes: Iterable[str] = ()) -> None:
        for stage, ms in timings_ms.items():
            self.stage_latency.labels(stage=stage).observe(ms / 1e3)
        self.grasps_returned.observe(grasps)
        for code in decline_codes:
            self.objects_declined.labels(code=code).inc()

    def render(self) -> bytes:
        return generate_latest(self.registry)
