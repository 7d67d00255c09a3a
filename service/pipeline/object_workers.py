"""Helper processes that take a share of a plan's per-object work.

Half of a plan is per object: the inferred hidden sides, the shape classifier's
input, the relation features and the grasp sampler. Each object's result depends
on that object and on what the plan computed before (the sampler's seeds are drawn
first, in order, on the plan's own thread), never on another object's result, so a
plan is the same to the bit whichever process works out which object. The work is
numpy on arrays of a few hundred points, which holds the GIL: threads could not
share it (a per-object map on a thread pool was slower than one thread), processes
can. ``ObjectWorkers.run`` sends a share of the tasks to each idle helper, runs the
rest itself meanwhile, and returns the results in the tasks' order.

Each helper is a spawned process (the server's threads are never forked) on a pipe
of its own. The plan's thread pickles and sends a share itself: through
``concurrent.futures.ProcessPoolExecutor`` a share waited for the pool's feeder
thread, which waits for the GIL the plan's thread holds (up to the 5 ms switch
interval), and half of the gain went. A plan that finds no helper idle (another
plan has them) runs all its tasks itself rather than wait. A helper that dies
(killed, out of memory) costs no plan: its share runs on the plan's thread, and a
new helper starts in the background.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import importlib
import logging
import multiprocessing
import signal
import threading
from collections.abc import Callable, Sequence
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from typing import Any, TypeVar

from service.runtime.blas_threads import limit_blas_threads

T = TypeVar("T")
log = logging.getLogger("graspd")

# glibc's mallopt parameters.
_M_TRIM_THRESHOLD, _M_MMAP_THRESHOLD = -1, -3
# A fresh process's malloc gives large freed blocks back to the kernel (mmap threshold,
# heap trimming), so every task faulted its arrays' pages in again: ~1,300 page faults and
# ~3 ms of system time on a 10 ms share of the standard scene. Keeping them costs a few MB.
_KEEP_BYTES = 64 << 20
READY_TIMEOUT_S = 120.0  # a helper's start: spawn, imports, malloc set-up
STOP_TIMEOUT_S = 5.0
PRELOAD = ("service.pipeline.run",)  # every stage's module, so no plan pays a helper's imports


def _helper_main(connection: Connection, blas_threads: int, preload: tuple[str, ...]) -> None:
    """A helper process: set up, say "ready", then run each share it is sent and send
    back (True, results), or (False, what went wrong) so the plan runs the share itself
    and raises there. Ends when the server closes its end of the pipe; a Ctrl-C in the
    terminal is the server's to handle (it closes the pipe), not the helper's."""
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    libc_name = ctypes.util.find_library("c")
    if libc_name:
        libc = ctypes.CDLL(libc_name)
        if hasattr(libc, "mallopt"):  # glibc; another libc keeps its own policy
            libc.mallopt(_M_MMAP_THRESHOLD, _KEEP_BYTES)
            libc.mallopt(_M_TRIM_THRESHOLD, 4 * _KEEP_BYTES)
    for name in preload:
        importlib.import_module(name)
    limit_blas_threads(blas_threads)
    connection.send("ready")
    while True:
        try:
            tasks = connection.recv()
        except EOFError:
            return
        try:
            results = [task() for task in tasks]
        except Exception as exc:  # the plan's thread runs the share again and raises it there
            connection.send((False, f"{type(exc).__name__}: {exc}"))
        else:
            connection.send((True, results))


def split_by_cost(costs: Sequence[float], parts: int) -> list[list[int]]:
    """Task indices in ``parts`` shares of about equal total cost: the costliest task
    first, each to the share with the least so far (ties: the lowest share). Share 0 is
    the caller's. Deterministic, and each share in the tasks' order."""
    shares: list[list[int]] = [[] for _ in range(parts)]
    totals = [0.0] * parts
    for index in sorted(range(len(costs)), key=lambda i: (-costs[i], i)):
        lightest = min(range(parts), key=lambda p: (totals[p], p))
        shares[lightest].append(index)
        totals[lightest] += costs[index]
    return [sorted(share) for share in shares]


class _Helper:
    def __init__(self, process: BaseProcess, connection: Connection) -> None:
        self.process, self.connection = process, connection


class ObjectWorkers:
    """``processes`` helper processes shared by every plan in flight. Tasks must pickle:
    ``functools.partial`` of a module-level function with picklable arguments."""

    def __init__(self, processes: int, *, blas_threads: int = 1, preload: tuple[str, ...] = PRELOAD) -> None:
        if processes < 1:
            raise ValueError(f"processes must be >= 1, got {processes}")
        self.processes = processes
        self.blas_threads = blas_threads
        self.preload = preload
        self._context = multiprocessing.get_context("spawn")
        self._lock = threading.Lock()
        self._idle: list[_Helper] = []
        self._all: list[_Helper] = []
        self._closed = False
        self._starting = [self._start_helper() for _ in range(processes)]

    def _start_helper(self) -> threading.Thread:
        """Spawn a helper; a thread waits for its "ready" and then lets plans use it."""

        def wait_ready() -> None:
            ours, theirs = self._context.Pipe()
            process = self._context.Process(
                target=_helper_main,
                args=(theirs, self.blas_threads, self.preload),
                name="graspd-plan-helper",
                daemon=True,
            )
            process.start()
            theirs.close()
            helper = _Helper(process, ours)
            with self._lock:
                self._all.append(helper)
            try:
                ready = ours.poll(READY_TIMEOUT_S) and ours.recv() == "ready"
            except (EOFError, OSError):
                ready = False
            with self._lock:
                if ready and not self._closed:
                    self._idle.append(helper)
                    return
                if helper in self._all:
                    self._all.remove(helper)
            if not self._closed:
                log.warning("a plan helper process did not start; plans run without it")
            self._stop(helper)

        thread = threading.Thread(target=wait_ready, name="graspd-plan-helper-start", daemon=True)
        thread.start()
        return thread

    def start(self) -> None:
        """Wait until every helper is ready (they start in the background)."""
        for thread in list(self._starting):
            thread.join()
        with self._lock:
            self._starting = [thread for thread in self._starting if thread.is_alive()]

    def idle(self) -> int:
        """Helpers ready and not working for a plan now."""
        with self._lock:
            return len(self._idle)

    def run(self, tasks: Sequence[Callable[[], T]], costs: Sequence[float]) -> list[T]:
        """Every task's result, in order: one share (by ``costs``, ``split_by_cost``) to
        each idle helper, share 0 here while they work."""
        if len(tasks) != len(costs):
            raise ValueError(f"{len(tasks)} tasks but {len(costs)} costs")
        with self._lock:
            taken = self._idle[: max(len(tasks) - 1, 0)]
            del self._idle[: len(taken)]
        shares = split_by_cost(costs, len(taken) + 1)
        results: dict[int, T] = {}
        sent: list[tuple[_Helper, list[int]]] = []
        try:
            for helper, share in zip(taken, shares[1:], strict=True):
                try:
                    helper.connection.send([tasks[i] for i in share])
                    sent.append((helper, share))
                except (OSError, ValueError):  # it died since its last share
                    self._replace(helper)
                    results.update(zip(share, [tasks[i]() for i in share], strict=True))
            results.update(zip(shares[0], [tasks[i]() for i in shares[0]], strict=True))
        finally:  # every helper sent a share answers before it works for another plan
            answers = [(share, self._answer(helper)) for helper, share in sent]
        for share, answer in answers:
            if answer is None or not answer[0]:  # died, or its share raised: run it here (and raise here)
                results.update(zip(share, [tasks[i]() for i in share], strict=True))
            else:
                results.update(zip(share, answer[1], strict=True))
        return [results[i] for i in range(len(tasks))]

    def _answer(self, helper: _Helper) -> tuple[bool, Any] | None:
        """The helper's answer to its share, None when it died (a new one starts); it
        goes back to the idle ones otherwise."""
        try:
            answer = helper.connection.recv()
        except (EOFError, OSError):
            answer = None
        if answer is None:
            self._replace(helper)
            return None
        with self._lock:
            if not self._closed:
                self._idle.append(helper)
        return answer

    def _replace(self, helper: _Helper) -> None:
        """A helper died: stop it for good and start another in the background."""
        with self._lock:
            if self._closed:
                return
            log.warning("a plan helper process died; its share ran on the plan's thread, starting another")
            if helper in self._all:
                self._all.remove(helper)
            self._starting.append(self._start_helper())
        self._stop(helper)

    @staticmethod
    def _stop(helper: _Helper) -> None:
        helper.connection.close()  # the helper reads EOF and returns
        helper.process.join(STOP_TIMEOUT_S)
        if helper.process.is_alive():
            helper.process.kill()
            helper.process.join(STOP_TIMEOUT_S)

    def close(self) -> None:
        """Stop every helper (after the plans using them are done)."""
        with self._lock:
            self._closed = True
            helpers, self._all, self._idle = list(self._all), [], []
        for helper in helpers:
            self._stop(helper)
