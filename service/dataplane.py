"""The transport-agnostic core both transports call: readiness, warm-up, ``plan()``, metrics.

Each transport decodes its wire type into numpy + ``PlanOptions``, calls
``Planner.plan`` and encodes the ``Plan``; nothing pipeline-specific lives in
the transports. Readiness: the planner is not ready until one warm-up plan on a
small synthetic cloud has run (this is where model loading will go); listeners
(the gRPC health service, the ``graspd_ready`` gauge) hear when it becomes ready.
"""

from __future__ import annotations

import logging
import threading
import time
from typing import Callable

import numpy as np

from service.errors import GraspdError, NotReady, status_for
from service.metrics import Metrics
from service.params import Limits, PlanOptions
from service.pipeline import plan
from service.results import Plan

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


def status_name(error: BaseException) -> str:
    if isinstance(error, GraspdError):
        return status_for(error).grpc_code.name
    return "INTERNAL"


class Planner:
    def __init__(self, limits: Limits, metrics: Metrics) -> None:
        self.limits = limits
        self.metrics = metrics
        self._ready = threading.Event()
        self._lock = threading.Lock()
        self._listeners: list[Callable[[], None]] = []
        self._warm_up_thread: threading.Thread | None = None
        self.warm_up_error: str | None = None

    @property
    def ready(self) -> bool:
        return self._ready.is_set()

    def wait_ready(self, timeout: float | None = None) -> bool:
        return self._ready.wait(timeout)

    def add_ready_listener(self, callback: Callable[[], None]) -> None:
        with self._lock:
            self._listeners.append(callback)
            ready = self.ready
        if ready:
            callback()

    def warm_up(self) -> None:
        """Run one plan on ``warm_up_cloud()``; then mark ready and tell the listeners."""
        start = time.perf_counter()
        try:
            plan(warm_up_cloud(), PlanOptions(), limits=Limits())
        except Exception as exc:  # a broken pipeline must not look ready
            self.warm_up_error = f"{type(exc).__name__}: {exc}"
            log.exception("warm-up plan failed; staying not ready")
            return
        log.info("warm-up plan done in %.0f ms; ready", (time.perf_counter() - start) * 1e3)
        with self._lock:
            self._ready.set()
            listeners = list(self._listeners)
        self.metrics.ready.set(1)
        for callback in listeners:
            callback()

    def start_warm_up(self) -> threading.Thread:
        """Warm up in a background thread (once); liveness answers meanwhile."""
        with self._lock:
            if self._warm_up_thread is None:
                self._warm_up_thread = threading.Thread(target=self.warm_up, name="graspd-warm-up", daemon=True)
                self._warm_up_thread.start()
            return self._warm_up_thread

    def plan(self, points: np.ndarray, options: PlanOptions) -> Plan:
        if not self.ready:
            raise NotReady("", "the server is warming up; retry shortly (see /readyz or the gRPC health service)")
        result = plan(points, options, limits=self.limits)
        self.metrics.observe_plan(result.timings_ms, len(result.grasps))
        return result
