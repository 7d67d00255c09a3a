"""The transport-agnostic core both transports call: readiness, warm-up, ``plan()``, metrics.

Each transport decodes its wire type into numpy + ``PlanOptions``, calls
``Planner.plan`` and encodes the ``Plan``; nothing pipeline-specific lives in
the transports. Readiness: the planner is not ready until one warm-up plan on a
small synthetic cloud has run with the loaded models (the models themselves are
loaded before the planner is built: ``graspd serve`` refuses to start when one is
missing or corrupt, so a replica never serves without the models it was told to
load); listeners (the gRPC health service, the ``graspd_ready`` gauge) hear when
it becomes ready, and again when it stops being ready because the server is
draining (SIGTERM). ``Planner.from_settings`` builds it from the server settings.

Admission: at most ``max_in_flight`` plans run at once; ``plan`` refuses one
more at once with ``Overloaded`` (HTTP 429 / gRPC RESOURCE_EXHAUSTED) rather
than queueing it. Deadlines: ``plan(..., deadline=t)`` (``time.monotonic()``
seconds) does not start a plan whose deadline has passed (``DeadlineExceeded``).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Callable

import numpy as np

from service.core.errors import DeadlineExceeded, GraspdError, NotReady, Overloaded, ResourceExhausted
from service.core.params import Limits, PlanOptions, SampleParams, ScoreParams
from service.core.results import Plan
from service.pipeline.object_workers import ObjectWorkers
from service.pipeline.run import plan
from service.runtime.model_slots import LoadedModels, smoke_test
from service.serving.metrics import Metrics
from service.serving.settings import Settings
from service.serving.wire import wire_error

log = logging.getLogger("graspd")


def warm_up_cloud() -> np.ndarray:
    """A 0.4 m square table (1 cm grid, z = 0) with one 6 x 4 x 8 cm box on it; float32, metres."""
    grid = np.mgrid[-0.2:0.2:0.01, -0.2:0.2:0.01].reshape(2, -1).T
    table = np.column_stack([grid, np.zeros(len(grid))])
    step = 0.005
    xs, ys, zs = np.arange(-0.03, 0.0301, step), np.arange(-0.02, 0.0201, step), np.arange(0.0, 0.0801, step)
    faces = [np.array([[x, y, 0.08] for x in xs for y in ys])]
    faces += [np.array([[x, s, z] for x in xs for z in zs]) for s in (-0.02, 0.02)]
    faces += [np.array([[s, y, z] for y in ys for z in zs]) for s in (-0.03, 0.03)]
    return np.concatenate([table, *faces]).astype("<f4")


class Planner:
    def __init__(
        self,
        limits: Limits,
        metrics: Metrics,
        *,
        max_in_flight: int | None = None,
        retry_after_s: int = 1,
        models: LoadedModels | None = None,
        plan_processes: int = 0,
        blas_threads: int = 1,
    ) -> None:
        self.limits = limits
        # One set of helpers for every plan in flight, so the processes stay bounded however many come in.
        self.workers = ObjectWorkers(plan_processes, blas_threads=blas_threads) if plan_processes > 0 else None
        self.models = models or LoadedModels()
        self.metrics = metrics
        self.max_in_flight = max_in_flight or 1_000_000
        self.retry_after_s = retry_after_s
        self._slots = threading.BoundedSemaphore(self.max_in_flight)
        self._in_flight = 0
        self._idle = threading.Condition()
        self._draining = threading.Event()
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._listeners: list[Callable[[], None]] = []
        self._warm_up_thread: threading.Thread | None = None
        self.warm_up_error: str | None = None
        self._stop_by: float | None = None  # time.monotonic() by which answers must be out; None = not stopping

    @classmethod
    def from_settings(cls, settings: Settings, metrics: Metrics, models: LoadedModels | None = None) -> Planner:
        """The one planner of a process: both transports share it (and its metrics) so that admission,
        readiness and the counters cover every plan, whichever transport it came in on."""
        return cls(
            settings.limits,
            metrics,
            max_in_flight=settings.max_in_flight,
            retry_after_s=settings.retry_after_s,
            models=models,
            plan_processes=settings.plan_processes,
            blas_threads=settings.blas_threads,
        )

    @property
    def ready(self) -> bool:
        return self._ready.is_set() and not self._draining.is_set()

    @property
    def draining(self) -> bool:
        return self._draining.is_set()

    @property
    def in_flight(self) -> int:
        return self._in_flight

    @property
    def stop_by(self) -> float | None:
        """When the listeners stop (``time.monotonic()``), so that a request still waiting for
        its plan answers "shutting down" before the HTTP server cuts it off; None until then."""
        return self._stop_by

    def stopping(self, grace_s: float) -> None:
        """The listeners stop accepting now and cut off what is still open in ``grace_s``."""
        self._stop_by = time.monotonic() + grace_s

    def start_draining(self) -> None:
        """Not ready from now on (readiness 503, gRPC health NOT_SERVING); plans still run."""
        with self._lock:
            if self._draining.is_set():
                return
            self._draining.set()
            listeners = list(self._listeners)
        self.metrics.ready.set(0)
        log.info("draining: readiness off", extra={"in_flight": self._in_flight})
        for callback in listeners:
            callback()

    def wait_idle(self, timeout: float | None = None) -> bool:
        """Block until no plan runs (True) or ``timeout`` s pass (False)."""
        with self._idle:
            return self._idle.wait_for(lambda: self._in_flight == 0, timeout)

    def wait_ready(self, timeout: float | None = None) -> bool:
        return self._ready.wait(timeout)

    def add_ready_listener(self, callback: Callable[[], None]) -> None:
        """``callback()`` on every readiness change (read ``ready``); at once when already ready."""
        with self._lock:
            self._listeners.append(callback)
            ready = self.ready
        if ready:
            callback()

    def warm_up(self) -> None:
        """Run one plan on ``warm_up_cloud()``; then mark ready and tell the listeners."""
        start = time.perf_counter()
        try:
            smoke_test(self.models)
            if self.workers is not None:  # started (and the stages' modules loaded) before "ready"
                self.workers.start()
            # the learned scorer too, so its crop and network have run once before "ready" (the
            # success scorer adds only its small network to the analytic path, and smoke_test ran that)
            scorer = "combined" if self.models.grasp_quality is not None else "analytic"
            # and the grasp proposal, so a card it cannot read stops the server here, not a request
            proposal_weight = 0.5 if self.models.grasp_proposal is not None else 0.0
            plan(
                warm_up_cloud(),
                PlanOptions(score=ScoreParams(scorer=scorer), sample=SampleParams(proposal_weight=proposal_weight)),
                limits=Limits(),
                models=self.models,
                workers=self.workers,
            )
        except Exception as exc:  # a broken pipeline must not look ready
            self.warm_up_error = f"{type(exc).__name__}: {exc}"
            log.exception("warm-up plan failed; staying not ready")
            return
        log.info("warm-up plan done in %.0f ms; ready", (time.perf_counter() - start) * 1e3)
        with self._lock:
            self._ready.set()
            listeners = list(self._listeners)
        self.metrics.ready.set(1 if self.ready else 0)
        for callback in listeners:
            callback()

    def start_warm_up(self) -> threading.Thread:
        """Warm up in a background thread (once); liveness answers meanwhile."""
        with self._lock:
            if self._warm_up_thread is None:
                self._warm_up_thread = threading.Thread(target=self.warm_up, name="graspd-warm-up", daemon=True)
                self._warm_up_thread.start()
            return self._warm_up_thread

    def plan(
        self,
        points: np.ndarray,
        options: PlanOptions,
        *,
        deadline: float | None = None,
        rgb: np.ndarray | None = None,
    ) -> Plan:
        """Run one plan if warmed up, a slot is free and ``deadline`` (monotonic s) has not passed;
        ``rgb``: the points' colours, when the request had them."""
        if not self._ready.is_set():
            raise NotReady("", "the server is warming up; retry shortly (see /readyz or the gRPC health service)")
        if deadline is not None and time.monotonic() >= deadline:
            raise DeadlineExceeded("", "the request deadline passed before the plan started; it was not run")
        if not self._slots.acquire(blocking=False):
            self.metrics.overloaded.inc()
            raise Overloaded(
                "",
                f"{self.max_in_flight} plans are already in flight on this replica (the limit); "
                f"retry after {self.retry_after_s} s or on another replica",
            )
        with self._idle:
            self._in_flight += 1
            self.metrics.in_flight.set(self._in_flight)
        try:
            result = plan(points, options, limits=self.limits, models=self.models, workers=self.workers, rgb=rgb)
        except GraspdError as exc:  # the pipeline names PlanOptions attributes; the client sent request paths
            raise wire_error(exc) from None
        except MemoryError:
            raise ResourceExhausted(
                "", "the plan needed more memory than this replica has; send fewer points or a coarser voxel_size"
            ) from None
        finally:
            self._slots.release()
            with self._idle:
                self._in_flight -= 1
                self.metrics.in_flight.set(self._in_flight)
                self._idle.notify_all()
        declined = [obj.decline_code for obj in result.objects if obj.decline_code != "NOT_DECLINED"]
        self.metrics.observe_plan(result.timings_ms, len(result.grasps), declined)
        return result
