"""Start a real ``graspd serve`` on free loopback ports and wait until it is ready.

Used by the benchmarks (and the test fixtures) so both talk to the same thing a
robot would: the console script in a subprocess, REST and gRPC, readiness
checked over both transports with a bounded wait.
"""

from __future__ import annotations

import contextlib
import os
import signal
import socket
import ssl
import subprocess
import sys
import threading
import time
from pathlib import Path

import grpc
import httpx
from grpc_health.v1 import health_pb2, health_pb2_grpc

from client.credentials import TlsFiles
from client.graspd_client import grpc_channel, ssl_context

REPO_ROOT = Path(__file__).resolve().parent.parent


def free_port(host: str = "127.0.0.1") -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind((host, 0))
        return sock.getsockname()[1]


def graspd_command() -> list[str]:
    script = Path(sys.executable).parent / "graspd"
    return [str(script)] if script.exists() else [sys.executable, "-m", "client.cli"]


def exit_on_sigterm() -> None:
    """SIGTERM (a ``kill``, a job control's stop) exits through ``SystemExit``, so the
    ``with LocalServer(...)`` blocks and ``finally`` clauses of a process that started servers
    stop them rather than leaving them running without a parent. ``LocalServer.start`` calls it.
    It leaves a handler the process set itself alone, and only the main thread may set one."""

    def handler(signum: int, frame: object) -> None:
        raise SystemExit(128 + signum)

    if threading.current_thread() is threading.main_thread() and signal.getsignal(signal.SIGTERM) == signal.SIG_DFL:
        signal.signal(signal.SIGTERM, handler)


class LocalServer:
    """``with LocalServer(log_path) as server:`` -> ``server.http_url``, ``server.grpc_target``."""

    def __init__(
        self,
        log_path: Path,
        *,
        extra_args: list[str] | None = None,
        env: dict[str, str] | None = None,
        ready_timeout_s: float = 90.0,
        tls_ca: str | None = None,
        tls_cert: str | None = None,
        tls_key: str | None = None,
        command_prefix: list[str] | None = None,
    ) -> None:
        """``tls_ca`` (+ ``tls_cert``/``tls_key`` for mutual TLS): how the readiness checks talk to a TLS
        server. ``command_prefix``: e.g. ``["taskset", "-c", "0"]`` to pin the server to a core."""
        self.command_prefix = list(command_prefix or [])
        self.tls: TlsFiles = {"tls_ca": tls_ca, "tls_cert": tls_cert, "tls_key": tls_key}
        self.log_path = Path(log_path)
        self.extra_args = list(extra_args or [])
        self.env = dict(env or {})
        self.ready_timeout_s = ready_timeout_s
        self.http_port, self.grpc_port = free_port(), free_port()
        self.http_url = f"{'https' if tls_ca else 'http'}://127.0.0.1:{self.http_port}"
        self.grpc_target = f"127.0.0.1:{self.grpc_port}"
        self.process: subprocess.Popen | None = None

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-5000:] if self.log_path.exists() else ""

    def start(self) -> LocalServer:
        ports = ["--http-port", str(self.http_port), "--grpc-port", str(self.grpc_port)]
        command = [*self.command_prefix, *graspd_command(), "serve", "--host", "127.0.0.1", *ports, *self.extra_args]
        env = dict(os.environ, PYTHONPATH=str(REPO_ROOT), **self.env)
        self.log_path.parent.mkdir(parents=True, exist_ok=True)
        exit_on_sigterm()
        with open(self.log_path, "wb") as log_file:
            self.process = subprocess.Popen(command, cwd=REPO_ROOT, env=env, stdout=log_file, stderr=subprocess.STDOUT)
        try:
            self.wait_ready()
        except BaseException:
            self.stop()
            raise
        return self

    def wait_ready(self) -> None:
        assert self.process is not None
        deadline = time.monotonic() + self.ready_timeout_s
        rest_ready = grpc_ready = False
        context = ssl_context(**self.tls)
        verify: ssl.SSLContext | bool = context if context is not None else True
        with grpc_channel(self.grpc_target, **self.tls) as channel:
            health = health_pb2_grpc.HealthStub(channel)
            while time.monotonic() < deadline:
                if self.process.poll() is not None:
                    raise RuntimeError(f"graspd serve exited with {self.process.returncode}:\n{self.log()}")
                with contextlib.suppress(httpx.HTTPError):  # not listening yet: try again
                    ready = httpx.get(f"{self.http_url}/readyz", timeout=2.0, verify=verify).status_code == 200
                    rest_ready = rest_ready or ready
                try:
                    status = health.Check(health_pb2.HealthCheckRequest(service=""), timeout=2.0).status
                    grpc_ready = grpc_ready or status == health_pb2.HealthCheckResponse.SERVING
                except grpc.RpcError:
                    pass
                if rest_ready and grpc_ready:
                    return
                time.sleep(0.2)
        raise TimeoutError(
            f"graspd not ready after {self.ready_timeout_s} s (rest={rest_ready}, grpc={grpc_ready}):\n{self.log()}"
        )

    def stop(self) -> None:
        if self.process is None or self.process.poll() is not None:
            return
        self.process.terminate()
        try:
            self.process.wait(timeout=15)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait(timeout=5)

    def __enter__(self) -> LocalServer:
        return self.start()

    def __exit__(self, *exc_info: object) -> None:
        self.stop()
