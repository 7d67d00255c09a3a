"""``graspd bench load``: bounded load runs through the compose file's nginx, run natively.

Starts two ``graspd serve`` replicas on loopback and Debian's nginx with
``docker/nginx/graspd.conf.template`` (``client.balancer``), then:

1. **sustained**: a closed loop of ``replicas x max_in_flight`` clients for
   ``--duration-s``, behind a balancer with 1 replica, then with 2: requests per
   second, p50 / p95 / p99, errors; and the 2 : 1 ratio.
2. **overload**: an open loop at ``--overload-factor`` (2) x the 1-replica rate
   against 1 replica, no client retries: how many were refused as overloaded
   (429 / RESOURCE_EXHAUSTED), how the accepted ones fared, and whether
   ``/healthz`` and ``/readyz`` kept answering (their latency while overloaded).
3. **memory**: RSS of a replica after warm-up, and after ``--memory-minutes`` of
   closed-loop load (sampled along the way).
4. **fault**: 2 replicas, an open loop at ``--fault-load`` (0.8) x the 1-replica
   rate with client retries on, so that the survivor alone has room for the load (how a
   deployment is sized for the loss of a replica; the overload run above is where refusals are
   measured); one replica is SIGKILLed halfway: requests that failed for the
   client, and from nginx's access log when the balancer stopped sending to the
   dead replica (passive checks: ``max_fails=1 fail_timeout=5s``, so it is
   tried again every 5 s, and each such try is retried on the live one).

``--external`` runs against a topology that is already up (the compose file's, in
containers: ``scripts/containers.sh faults``) instead of starting one: ``--http``
/ ``--grpc`` are its balancer; sustained load at 2 replicas, then at 1 after
``--one-replica-command`` took one out (``--restore-command`` brings it back and
``--ready-url`` says when it is ready again); then one fault run per ``--fault
NAME=COMMAND`` (e.g. ``sigkill="podman kill --signal KILL graspd-2"``,
``stop="podman stop graspd-2"``), the command run halfway, client retries on;
``--access-log-command`` prints the balancer's JSON access log and
``--dead-upstreams`` names the victim's addresses in it.

Client retries (``--retries``) are ``client.graspd_client.RetryPolicy``: a refused
plan (429 / ``RESOURCE_EXHAUSTED`` with a retry time) after the server's
Retry-After plus jitter, ``UNAVAILABLE`` / 502 / 503 / a failed connection after a
jittered back-off, all within the request timeout.

Every run is bounded by its duration (plus at most one request timeout).
The cloud is the standard synthetic D415 view (~290k points, base frame), the
transport gRPC (``--transport rest`` for REST JSON). Writes ``load.json`` and
``load.md`` to ``--out`` and prints the markdown. The machine's other load
shows in the numbers: say what else ran.
"""

from __future__ import annotations

import argparse
import base64
import json
import os
import platform
import shlex
import signal
import subprocess
import tempfile
import threading
import time
from collections.abc import Callable
from concurrent.futures import ThreadPoolExecutor
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from client.balancer import FAIL_TIMEOUT_S, MAX_FAILS, NativeBalancer
from client.bench.common import standard_cloud, write_report
from client.graspd_client import GrpcClient, PlanError, RestClient, RetryPolicy
from client.local_server import LocalServer

OVERLOAD_CODES = frozenset({"RESOURCE_EXHAUSTED", "HTTP_429"})
THREAD_VARS = ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS")
WARM_PLANS = 10  # full-size plans before the "after warm-up" RSS reading
COMMAND_TIMEOUT_S = 120.0  # --one-replica-command, --restore-command, --fault commands, each
READY_TIMEOUT_S = 120.0


@dataclass(frozen=True)
class Sample:
    start: float  # time.monotonic() when the request was issued (first attempt)
    latency_s: float  # until the last attempt's answer
    code: str  # "OK", a gRPC code name, "HTTP_<status>", or "CONNECT" / "TIMEOUT"
    attempts: int
    retried_codes: tuple[str, ...] = ()  # what the attempts before the last one got


def rss_mib(pid: int) -> float:
    """Resident set size of a process, MiB (Linux /proc)."""
    with open(f"/proc/{pid}/status") as status:
        for line in status:
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024.0
    raise RuntimeError(f"no VmRSS for pid {pid}")


def _code(error: PlanError) -> str:
    return f"HTTP_{error.http_status}" if error.http_status is not None else error.code


class Caller:
    """One plan call through the balancer (thread-safe), optionally with client retries (``RetryPolicy``
    with ``retries`` + 1 tries at most, all within ``timeout_s``)."""

    def __init__(
        self, transport: str, http_url: str, grpc_target: str, points: np.ndarray, *, timeout_s: float, retries: int = 0
    ) -> None:
        self.transport, self.timeout_s = transport, timeout_s
        self.policy = RetryPolicy(max_attempts=retries + 1) if retries > 0 else None
        if transport == "grpc":
            self.grpc = GrpcClient(grpc_target, timeout=timeout_s)
            self.request = self.grpc.request(points)
        else:
            self.rest = RestClient(http_url, timeout=timeout_s)
            self.body = json.dumps(
                {"cloud": {"points": base64.b64encode(np.asarray(points, "<f4").tobytes()).decode()}}
            ).encode()

    def once(self, timeout_s: float) -> None:
        """One try; ``PlanError`` on failure (a failed REST connection: ``UNAVAILABLE``, a timeout: ``TIMEOUT``)."""
        if self.transport == "grpc":
            self.grpc.plan_message(self.request, timeout=timeout_s)
            return
        try:
            self.rest.post_plan(self.body, "application/json", timeout=timeout_s)
        except httpx.TimeoutException as exc:
            raise PlanError("TIMEOUT", str(exc)) from exc
        except httpx.HTTPError as exc:
            raise PlanError("UNAVAILABLE", f"connection: {exc}") from exc

    def __call__(self) -> Sample:
        start = time.monotonic()
        retried: list[str] = []
        code = "OK"
        try:
            if self.policy is None:
                self.once(self.timeout_s)
            else:
                self.policy.call(self.once, self.timeout_s, on_retry=lambda error: retried.append(_code(error)))
        except PlanError as error:
            code = _code(error)
        return Sample(start, time.monotonic() - start, code, len(retried) + 1, tuple(retried))

    def close(self) -> None:
        if self.transport == "grpc":
            self.grpc.close()
        else:
            self.rest.close()


def closed_loop(call: Callable[[], Sample], concurrency: int, duration_s: float) -> list[Sample]:
    """``concurrency`` clients, each sending its next request when the last is answered."""
    samples: list[Sample] = []
    lock = threading.Lock()
    end = time.monotonic() + duration_s

    def client() -> None:
        while time.monotonic() < end:
            sample = call()
            with lock:
                samples.append(sample)

    threads = [threading.Thread(target=client, daemon=True) for _ in range(concurrency)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    return samples


def open_loop(
    call: Callable[[], Sample],
    rate_rps: float,
    duration_s: float,
    *,
    on_tick: Callable[[float], None] | None = None,
    max_threads: int = 128,
) -> list[Sample]:
    """Requests issued at a fixed rate whatever the answers (up to ``max_threads`` outstanding)."""
    samples: list[Sample] = []
    lock = threading.Lock()
    interval = 1.0 / rate_rps
    start = time.monotonic()

    def run() -> None:
        sample = call()
        with lock:
            samples.append(sample)

    with ThreadPoolExecutor(max_workers=max_threads) as pool:
        for n in range(int(rate_rps * duration_s + 1e-9)):
            delay = start + n * interval - time.monotonic()
            if delay > 0:
                time.sleep(delay)
            if on_tick is not None:
                on_tick(time.monotonic() - start)
            pool.submit(run)
    return samples


def summarize(samples: list[Sample], duration_s: float) -> dict[str, Any]:
    ok = np.array([s.latency_s for s in samples if s.code == "OK"]) * 1e3
    errors: dict[str, int] = {}
    for s in samples:
        if s.code != "OK":
            errors[s.code] = errors.get(s.code, 0) + 1
    pct = (lambda q: float(np.percentile(ok, q))) if len(ok) else (lambda q: float("nan"))
    retried_codes = sorted({c for s in samples for c in s.retried_codes})
    return {
        "requests": len(samples),
        "ok": int(len(ok)),
        "errors": sum(errors.values()),
        "errors_by_code": errors,
        "ok_per_s": len(ok) / duration_s,
        "p50_ms": pct(50),
        "p95_ms": pct(95),
        "p99_ms": pct(99),
        "retried": sum(1 for s in samples if s.attempts > 1),
        "retried_after": {code: sum(s.retried_codes.count(code) for s in samples) for code in retried_codes},
    }


def probe_health(http_url: str, stop: threading.Event, period_s: float = 0.2) -> list[tuple[float, int]]:
    """(latency ms, status) of GET /healthz and /readyz, alternating, until ``stop``."""
    results: list[tuple[float, int]] = []
    with httpx.Client(base_url=http_url, timeout=5.0) as http:
        i = 0
        while not stop.is_set():
            path = ("/healthz", "/readyz")[i % 2]
            start = time.perf_counter()
            try:
                status = http.get(path).status_code
            except httpx.HTTPError:
                status = 0
            results.append(((time.perf_counter() - start) * 1e3, status))
            i += 1
            stop.wait(period_s)
    return results


def access_entries(balancer: NativeBalancer) -> list[dict[str, Any]]:
    if not balancer.access_log.exists():
        return []
    return json_lines(balancer.access_log.read_text())


def json_lines(text: str) -> list[dict[str, Any]]:
    """The access-log entries in ``text`` (one JSON object a line; other lines, e.g. nginx notices, skipped)."""
    entries = []
    for line in text.splitlines():
        line = line.strip()
        if line.startswith("{"):
            try:
                entry = json.loads(line)
            except ValueError:
                continue
            if "msec" in entry:
                entries.append(entry)
    return entries


def fault_run(
    caller: Caller,
    rate: float,
    duration_s: float,
    act: Callable[[], None],
    entries: Callable[[], list[dict[str, Any]]],
    dead: set[str],
) -> dict[str, Any]:
    """An open loop at ``rate`` for ``duration_s`` with ``act()`` (kill or stop a replica) halfway, and what
    the client and the balancer's access log saw: failures, retries, when the balancer stopped sending
    to the replica at ``dead`` (its upstream addresses)."""
    before = len(entries())
    acted_at: dict[str, float] = {}

    def on_tick(elapsed: float) -> None:
        if "t" not in acted_at and elapsed >= duration_s / 2:
            acted_at["t"] = time.time()
            acted_at["mono"] = time.monotonic()
            act()

    samples = open_loop(caller, rate, duration_s, on_tick=on_tick)
    time.sleep(0.5)
    after_all = entries()[before:]
    fault = summarize(samples, duration_s)
    fault["offered_per_s"] = rate
    act_t = acted_at.get("t", float("nan"))
    after = [e for e in after_all if float(e["msec"]) >= act_t]
    to_dead = [round(float(e["msec"]) - act_t, 3) for e in after if any(addr in e["upstream"] for addr in dead)]
    fault["requests_after_kill"] = len(after)
    fault["balancer_tries_to_dead_replica_s_after_kill"] = to_dead
    fault["balancer_first_try_to_dead_replica_s"] = to_dead[0] if to_dead else None
    # Passive checks: after a failed try nginx skips the peer for fail_timeout, then tries it once more.
    burst_end = to_dead[0] if to_dead else 0.0
    for t in to_dead[1:]:
        if t - burst_end > 1.0:
            break
        burst_end = t
    fault["balancer_stopped_sending_s_after_kill"] = burst_end if to_dead else 0.0
    fault["failed_in_flight_at_kill"] = sum(
        1 for s in samples if s.attempts > 1 and s.start <= acted_at.get("mono", 0) <= s.start + s.latency_s
    )
    fault["client_visible_failures"] = fault["errors"]
    return fault


def run_all(args: argparse.Namespace, log: Callable[[str], None]) -> dict[str, Any]:
    _scene, rendered = standard_cloud(args.seed)
    points = rendered.points_world.astype("<f4")
    report: dict[str, Any] = {
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
        "transport": args.transport,
        "points": int(len(points)),
        "duration_s": args.duration_s,
        "max_in_flight": args.max_in_flight,
        "pin_cores": args.pin_cores,
        "balancer": f"nginx (docker/nginx/graspd.conf.template), max_fails={MAX_FAILS} fail_timeout={FAIL_TIMEOUT_S}s",
    }
    with tempfile.TemporaryDirectory(prefix="graspd-load-") as tmp_name:
        tmp = Path(tmp_name)
        serve_args = [
            "--max-in-flight",
            str(args.max_in_flight),
            "--log-level",
            "warning",
            "--request-timeout-s",
            str(args.timeout_s),
        ]
        replicas: list[LocalServer] = []
        try:
            for i in range(2):
                pin: dict[str, Any] = {}
                # One core per replica, as a container with cpus: 1 (numerical libraries on one thread).
                if args.pin_cores:
                    core = sorted(os.sched_getaffinity(0))[i % len(os.sched_getaffinity(0))]
                    pin = {"command_prefix": ["taskset", "-c", str(core)], "env": dict.fromkeys(THREAD_VARS, "1")}
                replicas.append(LocalServer(tmp / f"graspd-{i}.log", extra_args=serve_args, **pin).start())
            report["rss_after_warm_up_mib"] = [round(rss_mib(r.process.pid), 1) for r in replicas]  # type: ignore[union-attr]

            def balancer_for(name: str, members: list[LocalServer]) -> NativeBalancer:
                return NativeBalancer(
                    tmp / name,
                    rest=[m.http_url.removeprefix("http://") for m in members],
                    grpc=[m.grpc_target for m in members],
                ).start()

            # 1. sustained, 1 and 2 replicas
            sustained: dict[str, Any] = {}
            for count in (1, 2):
                balancer = balancer_for(f"nginx-{count}", replicas[:count])
                caller = Caller(
                    args.transport, balancer.http_url, balancer.grpc_target, points, timeout_s=args.timeout_s
                )
                try:
                    for _ in range(2 * count):
                        caller()  # warm the connections
                    sustained[str(count)] = sustained_run(caller, count, args, log)
                finally:
                    caller.close()
                    balancer.stop()
            rate_1 = sustained["1"]["ok_per_s"]
            rate_2 = sustained["2"]["ok_per_s"]
            report["sustained"] = sustained
            report["ratio_2_to_1"] = rate_2 / rate_1 if rate_1 else float("nan")

            # 2. overload: 1 replica, open loop at factor x its sustainable rate
            balancer = balancer_for("nginx-overload", replicas[:1])
            caller = Caller(args.transport, balancer.http_url, balancer.grpc_target, points, timeout_s=args.timeout_s)
            rate = max(args.overload_factor * rate_1, 0.5)
            log(
                f"overload: 1 replica, {rate:.1f} req/s open loop ({args.overload_factor:g} x {rate_1:.2f}), "
                f"{args.duration_s:g} s"
            )
            stop = threading.Event()
            health: list[tuple[float, int]] = []
            prober = threading.Thread(
                target=lambda: health.extend(probe_health(replicas[0].http_url, stop)), daemon=True
            )
            prober.start()
            try:
                samples = open_loop(caller, rate, args.duration_s)
            finally:
                stop.set()
                prober.join(10)
                caller.close()
                balancer.stop()
            overload = summarize(samples, args.duration_s)
            overload["offered_per_s"] = rate
            overload["overload_refusals"] = sum(
                n for code, n in overload["errors_by_code"].items() if code in OVERLOAD_CODES
            )
            latencies = np.array([ms for ms, _ in health]) if health else np.array([float("nan")])
            overload["health_probes"] = {
                "n": len(health),
                "non_200": sum(1 for _, status in health if status != 200),
                "p50_ms": float(np.percentile(latencies, 50)),
                "p99_ms": float(np.percentile(latencies, 99)),
                "max_ms": float(latencies.max()),
            }
            report["overload"] = overload

            # 3. memory: closed-loop load on replica 0 for N minutes
            balancer = balancer_for("nginx-memory", replicas[:1])
            caller = Caller(args.transport, balancer.http_url, balancer.grpc_target, points, timeout_s=args.timeout_s)
            minutes = args.memory_minutes
            pid = replicas[0].process.pid  # type: ignore[union-attr]
            for _ in range(WARM_PLANS):  # warm: the first full-size plans allocate the working set
                caller()
            rss_warm = rss_mib(pid)
            log(f"memory: {minutes:g} min of closed-loop load on one replica")
            curve: list[tuple[float, float]] = []
            stop = threading.Event()

            def sample_rss() -> None:
                t0 = time.monotonic()
                while not stop.wait(5.0):
                    curve.append((round(time.monotonic() - t0, 1), round(rss_mib(pid), 1)))

            sampler = threading.Thread(target=sample_rss, daemon=True)
            sampler.start()
            try:
                samples = closed_loop(caller, args.max_in_flight, minutes * 60.0)
            finally:
                stop.set()
                sampler.join(10)
                caller.close()
                balancer.stop()
            rss_after = rss_mib(pid)
            report["memory"] = {
                "minutes": minutes,
                "plans": sum(1 for s in samples if s.code == "OK"),
                "rss_after_start_mib": report["rss_after_warm_up_mib"][0],
                "warm_plans": WARM_PLANS,
                "rss_after_warm_up_mib": round(rss_warm, 1),
                "rss_after_load_mib": round(rss_after, 1),
                "growth_mib": round(rss_after - rss_warm, 1),
                "curve": curve,
            }

            # 4. fault: 2 replicas, kill one halfway, client retries on
            balancer = balancer_for("nginx-fault", replicas)
            caller = Caller(
                args.transport,
                balancer.http_url,
                balancer.grpc_target,
                points,
                timeout_s=args.timeout_s,
                retries=args.retries,
            )
            rate = max(args.fault_load * rate_1, 0.5)
            victim = replicas[1]
            log(
                f"fault: 2 replicas, {rate:.1f} req/s, SIGKILL one at {args.duration_s / 2:g} s, "
                f"client retries {args.retries}"
            )
            try:
                fault = fault_run(
                    caller,
                    rate,
                    args.duration_s,
                    lambda: victim.process.send_signal(signal.SIGKILL),  # type: ignore[union-attr]
                    lambda: access_entries(balancer),
                    {victim.http_url.removeprefix("http://"), victim.grpc_target},
                )
            finally:
                caller.close()
                balancer.stop()
            fault["client_retries"] = args.retries
            report["fault"] = fault
        finally:
            for replica in replicas:
                replica.stop()
    return report


def run_command(command: str) -> str:
    """Run a --*-command (split like a shell line, no shell); its stdout; a failure stops the bench."""
    result = subprocess.run(shlex.split(command), capture_output=True, text=True, timeout=COMMAND_TIMEOUT_S)
    if result.returncode != 0:
        raise RuntimeError(f"{command!r} exited with {result.returncode}: {result.stderr[-2000:]}")
    return result.stdout


def wait_ready(url: str, timeout_s: float = READY_TIMEOUT_S) -> float:
    """Seconds until GET ``url`` answered 200 (at most ``timeout_s``)."""
    start = time.monotonic()
    with httpx.Client(timeout=2.0) as http:
        while time.monotonic() - start < timeout_s:
            try:
                if http.get(url).status_code == 200:
                    return time.monotonic() - start
            except httpx.HTTPError:
                pass
            time.sleep(0.2)
    raise TimeoutError(f"{url} not ready after {timeout_s:g} s")


def run_external(args: argparse.Namespace, log: Callable[[str], None]) -> dict[str, Any]:
    """Sustained load at 2 and 1 replicas and the fault runs against a running balancer (``--external``)."""
    _scene, rendered = standard_cloud(args.seed)
    points = rendered.points_world.astype("<f4")
    report: dict[str, Any] = {
        "machine": f"{platform.node()} {platform.machine()} cpus={os.cpu_count()}",
        "mode": "external",
        "transport": args.transport,
        "points": int(len(points)),
        "duration_s": args.duration_s,
        "max_in_flight": args.max_in_flight,
        "balancer": f"{args.http} / {args.grpc}",
    }

    def restore() -> None:
        run_command(args.restore_command)
        ready_s = wait_ready(args.ready_url)
        # Passive checks: the balancer tries a peer it marked failed again after fail_timeout.
        time.sleep(FAIL_TIMEOUT_S + 1.0)
        log(f"restored the replica: ready {ready_s:.1f} s after the restore command")

    sustained: dict[str, Any] = {}
    caller = Caller(args.transport, args.http, args.grpc, points, timeout_s=args.timeout_s)
    try:
        for _ in range(4):
            caller()  # warm the connections and both replicas
        for count in (2, 1):
            if count == 1:
                run_command(args.one_replica_command)
            sustained[str(count)] = sustained_run(caller, count, args, log)
    finally:
        caller.close()
    restore()
    rate_1, rate_2 = sustained["1"]["ok_per_s"], sustained["2"]["ok_per_s"]
    report["sustained"] = sustained
    report["ratio_2_to_1"] = rate_2 / rate_1 if rate_1 else float("nan")

    faults: dict[str, Any] = {}
    dead = set(args.dead_upstreams.split(","))
    for spec in args.fault:
        name, command = spec.split("=", 1)
        rate = max(args.fault_load * rate_1, 0.5)
        caller = Caller(args.transport, args.http, args.grpc, points, timeout_s=args.timeout_s, retries=args.retries)
        worker: list[threading.Thread] = []

        def act(command: str = command, worker: list[threading.Thread] = worker) -> None:
            # podman stop waits out the drain: run it beside the load, not in the loop's way.
            thread = threading.Thread(target=run_command, args=(command,), daemon=True)
            thread.start()
            worker.append(thread)

        log(f"fault {name}: 2 replicas, {rate:.1f} req/s, {command!r} at {args.duration_s / 2:g} s")
        try:
            fault = fault_run(
                caller,
                rate,
                args.duration_s,
                act,
                lambda: json_lines(run_command(args.access_log_command)),
                dead,
            )
        finally:
            caller.close()
            for thread in worker:
                thread.join(COMMAND_TIMEOUT_S)
        fault["command"] = command
        fault["client_retries"] = args.retries
        faults[name] = {"fault": fault}
        restore()
    report["faults"] = faults
    return report


def sustained_run(
    caller: Callable[[], Sample], replicas: int, args: argparse.Namespace, log: Callable[[str], None]
) -> dict[str, Any]:
    """A closed loop of ``replicas * args.max_in_flight`` clients for ``args.duration_s``, summarised."""
    concurrency = replicas * args.max_in_flight
    log(f"sustained: {replicas} replica(s), {concurrency} clients, {args.duration_s:g} s")
    samples = closed_loop(caller, concurrency, args.duration_s)
    return {"concurrency": concurrency, **summarize(samples, args.duration_s)}


def sustained_lines(r: dict[str, Any]) -> list[str]:
    """The sustained runs' table at 1 and 2 replicas and their throughput ratio (markdown lines)."""
    lines = [
        "| replicas | clients | ok/s | p50 ms | p95 ms | p99 ms | errors |",
        "|---:|---:|---:|---:|---:|---:|---|",
    ]
    for count in ("1", "2"):
        s = r["sustained"][count]
        lines.append(
            f"| {count} | {s['concurrency']} | {s['ok_per_s']:.2f} | {s['p50_ms']:.0f} | {s['p95_ms']:.0f} "
            f"| {s['p99_ms']:.0f} | {s['errors']} {s['errors_by_code'] or ''} |"
        )
    return [*lines, "", f"2 : 1 replicas throughput ratio: **{r['ratio_2_to_1']:.2f}**", ""]


def external_markdown(r: dict[str, Any]) -> str:
    lines = [
        f"## graspd bench load --external: {r['transport']}, {r['points']:,}-point standard view, "
        f"through {r['balancer']}",
        "",
        f"max_in_flight = {r['max_in_flight']} per replica; each run {r['duration_s']:g} s. Machine: {r['machine']}",
        "",
        *sustained_lines(r),
    ]
    for name, run in r["faults"].items():
        f = run["fault"]
        lines += [
            f"**Fault {name}** (`{f['command']}` halfway, {f['offered_per_s']:.1f} req/s, "
            f"client retries {f['client_retries']}): {f['requests']} sent, "
            f"{f['client_visible_failures']} failed for the client {f['errors_by_code'] or ''}, "
            f"{f['retried']} needed a client retry (the failed tries got {f['retried_after']}); "
            f"p99 {f['p99_ms']:.0f} ms. Balancer: {f['requests_after_kill']} requests after the fault, "
            f"first try to the victim {f['balancer_first_try_to_dead_replica_s']} s after it, "
            f"stopped sending to it {f['balancer_stopped_sending_s_after_kill']:.2f} s after it; later passive "
            f"re-tries at {f['balancer_tries_to_dead_replica_s_after_kill'][1:]} s.",
            "",
        ]
    return "\n".join(lines)


def to_markdown(r: dict[str, Any]) -> str:
    pinned = "; each replica pinned to its own core" if r.get("pin_cores") else ""
    lines = [
        f"## graspd bench load: {r['transport']}, {r['points']:,}-point standard view, through {r['balancer']}",
        "",
        f"max_in_flight = {r['max_in_flight']} per replica{pinned}; "
        f"each run {r['duration_s']:g} s. Machine: {r['machine']}",
        "",
        *sustained_lines(r),
    ]
    o = r["overload"]
    h = o["health_probes"]
    lines += [
        f"**Overload** (1 replica, {o['offered_per_s']:.1f} req/s offered, no client retries): "
        f"{o['requests']} sent, {o['ok']} ok "
        f"({o['ok_per_s']:.2f}/s, p50 {o['p50_ms']:.0f} ms, p99 {o['p99_ms']:.0f} ms), "
        f"{o['overload_refusals']} refused as overloaded, "
        f"other errors {o['errors'] - o['overload_refusals']} {o['errors_by_code']}. "
        f"Health/readiness probes while overloaded: {h['n']}, "
        f"non-200 {h['non_200']}, p50 {h['p50_ms']:.1f} ms, p99 {h['p99_ms']:.1f} ms, max {h['max_ms']:.1f} ms.",
        "",
    ]
    m = r["memory"]
    lines += [
        f"**Memory** (one replica): RSS {m['rss_after_start_mib']:.0f} MiB after start (warm-up plan), "
        f"{m['rss_after_warm_up_mib']:.0f} MiB after "
        f"{m['warm_plans']} full-size plans, {m['rss_after_load_mib']:.0f} MiB after "
        f"{m['minutes']:g} min of load ({m['plans']} plans): {m['growth_mib']:+.0f} MiB. Curve (s, MiB): {m['curve']}",
        "",
    ]
    f = r["fault"]
    lines += [
        f"**Fault** (2 replicas, {f['offered_per_s']:.1f} req/s, one SIGKILLed halfway, "
        f"client retries {f['client_retries']}): "
        f"{f['requests']} sent, {f['client_visible_failures']} failed for the client {f['errors_by_code']}, "
        f"{f['retried']} needed a client retry "
        f"({f['failed_in_flight_at_kill']} of them in flight at the kill; "
        f"the failed attempts got {f['retried_after']}); "
        f"p99 {f['p99_ms']:.0f} ms. Balancer: first try to the dead replica "
        f"{f['balancer_first_try_to_dead_replica_s']} s after the kill, "
        f"stopped sending to it {f['balancer_stopped_sending_s_after_kill']:.2f} s after the kill; "
        "later passive re-tries at "
        f"{f['balancer_tries_to_dead_replica_s_after_kill'][1:]} s (each retried on the live replica by nginx).",
    ]
    return "\n".join(lines) + "\n"


def main(argv: list[str]) -> int:
    parser = argparse.ArgumentParser(
        prog="graspd bench load", description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    parser.add_argument("--out", type=Path, default=Path("bench-out/load"), help="folder for load.json and load.md")
    parser.add_argument(
        "--duration-s", type=float, default=20.0, help="length of each sustained / overload / fault run, s"
    )
    parser.add_argument(
        "--memory-minutes", type=float, default=1.0, help="minutes of load before the second RSS reading"
    )
    parser.add_argument(
        "--max-in-flight", type=int, default=os.cpu_count() or 1, help="GRASPD_MAX_IN_FLIGHT of each replica"
    )
    parser.add_argument(
        "--overload-factor", type=float, default=2.0, help="overload run: offered rate = this x the 1-replica rate"
    )
    parser.add_argument(
        "--retries",
        type=int,
        default=50,
        help="fault runs: client retries (RetryPolicy: 429 / RESOURCE_EXHAUSTED after Retry-After, UNAVAILABLE, "
        "502/503, connection errors), within --timeout-s",
    )
    external = parser.add_argument_group("--external: a topology that is already up (scripts/containers.sh faults)")
    external.add_argument("--external", action="store_true", help="use the balancer below instead of starting one")
    external.add_argument("--http", help="the balancer's REST base URL")
    external.add_argument("--grpc", help="the balancer's gRPC host:port")
    external.add_argument("--one-replica-command", help="takes one of the two replicas out (e.g. podman stop ...)")
    external.add_argument("--restore-command", help="brings it back (e.g. podman start ...)")
    external.add_argument("--ready-url", help="its /readyz URL: ready again after --restore-command")
    external.add_argument(
        "--fault",
        action="append",
        default=[],
        metavar="NAME=COMMAND",
        help="a fault run with COMMAND halfway (repeatable), e.g. sigkill='podman kill --signal KILL graspd-2'",
    )
    external.add_argument("--access-log-command", help="prints the balancer's JSON access log (e.g. podman logs ...)")
    external.add_argument("--dead-upstreams", help="the victim's upstream addresses in that log, comma separated")
    parser.add_argument(
        "--fault-load",
        type=float,
        default=0.8,
        help="fault runs: offered rate = this x the 1-replica rate (above 1 the survivor is overloaded and refuses "
        "plans, which the client's retries may not outlast)",
    )
    parser.add_argument("--timeout-s", type=float, default=30.0, help="per-request timeout, s")
    parser.add_argument("--transport", choices=("grpc", "rest"), default="grpc")
    parser.add_argument(
        "--pin-cores",
        action="store_true",
        help="pin each replica to its own core (taskset) with one-thread numerical libraries",
    )
    parser.add_argument("--seed", type=int, default=0, help="standard scene seed")
    parser.add_argument("--quiet", action="store_true")
    args = parser.parse_args(argv)
    if args.duration_s <= 0 or args.memory_minutes < 0 or args.max_in_flight < 1 or args.fault_load <= 0:
        parser.error("--duration-s > 0, --memory-minutes >= 0, --max-in-flight >= 1 and --fault-load > 0")

    def log(message: str) -> None:
        if not args.quiet:
            print(f"[load] {message}", flush=True)

    if args.external:
        needed = ("http", "grpc", "one_replica_command", "restore_command", "ready_url", "access_log_command")
        missing = [f"--{name.replace('_', '-')}" for name in needed if not getattr(args, name)]
        if missing or not args.dead_upstreams:
            parser.error(f"--external needs {', '.join(missing + ['--dead-upstreams'] * (not args.dead_upstreams))}")
        if any("=" not in spec for spec in args.fault):
            parser.error("--fault takes NAME=COMMAND")
        report = run_external(args, log)
        write_report(args.out, "load", report, external_markdown(report))
        return 0
    report = run_all(args, log)
    write_report(args.out, "load", report, to_markdown(report))
    return 0
