"""Helpers for the loopback tests: the test scene, the test server's limits, starting ``graspd serve``.

Imported by ``conftest.py`` and the test modules (pytest puts ``tests/`` on sys.path).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

REPO_ROOT = Path(__file__).resolve().parent.parent

# Limits the test server runs with.
TEST_MAX_POINTS = 20_000
TEST_MAX_BODY_BYTES = 1 << 20  # 1 MiB: also the gRPC max message size
TEST_MAX_LIST_POINTS = 8_000
READY_TIMEOUT_S = 90.0


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as sock:
        sock.bind(("127.0.0.1", 0))
        return sock.getsockname()[1]


def _box_surface(center: tuple[float, float, float], size: tuple[float, float, float], step: float = 0.004) -> np.ndarray:
    """Top and four sides of a box standing on z = 0 (no bottom), on a regular grid."""
    sx, sy, sz = size
    xs = np.arange(-sx / 2, sx / 2 + 1e-9, step)
    ys = np.arange(-sy / 2, sy / 2 + 1e-9, step)
    zs = np.arange(0.0, sz + 1e-9, step)
    faces = []
    gx, gy = np.meshgrid(xs, ys)
    faces.append(np.column_stack([gx.ravel(), gy.ravel(), np.full(gx.size, sz)]))
    gx, gz = np.meshgrid(xs, zs)
    for y in (-sy / 2, sy / 2):
        faces.append(np.column_stack([gx.ravel(), np.full(gx.size, y), gz.ravel()]))
    gy, gz = np.meshgrid(ys, zs)
    for x in (-sx / 2, sx / 2):
        faces.append(np.column_stack([np.full(gy.size, x), gy.ravel(), gz.ravel()]))
    return np.concatenate(faces) + np.asarray(center)


def table_scene() -> np.ndarray:
    """A 0.6 m table (1 cm grid at z = 0, base frame, metres) with two boxes; ~5800 points, float32.

    Noise-free on purpose: the table plane is exact, so RANSAC finds the same
    plane whatever points it draws and plans are comparable bit for bit.
    """
    grid = np.mgrid[-0.3:0.3:0.01, -0.3:0.3:0.01].reshape(2, -1).T
    table = np.column_stack([grid, np.zeros(len(grid))])
    boxes = [_box_surface((0.05, 0.0, 0.0), (0.04, 0.06, 0.08)), _box_surface((-0.12, 0.1, 0.0), (0.05, 0.05, 0.05))]
    return np.concatenate([table, *boxes]).astype("<f4")


@dataclass(frozen=True)
class Server:
    http_url: str
    grpc_target: str
    process: subprocess.Popen
    log_path: Path

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")[-5000:]


def _graspd_command() -> list[str]:
    script = Path(sys.executable).parent / "graspd"
    if script.exists():
        return [str(script)]
    return [sys.executable, "-m", "service.cli"]


def _wait_ready(server: Server, deadline: float) -> None:
    import grpc
    import httpx
    from grpc_health.v1 import health_pb2, health_pb2_grpc

    rest_ready = grpc_ready = False
    with grpc.insecure_channel(server.grpc_target) as channel:
        health = health_pb2_grpc.HealthStub(channel)
        while time.monotonic() < deadline:
            if server.process.poll() is not None:
                raise RuntimeError(f"graspd serve exited with {server.process.returncode}:\n{server.log()}")
            try:
                rest_ready = rest_ready or httpx.get(f"{server.http_url}/readyz", timeout=2.0).status_code == 200
            except httpx.HTTPError:
                pass
            try:
                status = health.Check(health_pb2.HealthCheckRequest(service=""), timeout=2.0).status
                grpc_ready = grpc_ready or status == health_pb2.HealthCheckResponse.SERVING
            except grpc.RpcError:
                pass
            if rest_ready and grpc_ready:
                return
            time.sleep(0.2)
    raise TimeoutError(f"graspd not ready after {READY_TIMEOUT_S} s (rest={rest_ready}, grpc={grpc_ready}):\n{server.log()}")


def start_server(log_path: Path) -> Server:
    """``graspd serve`` on two free loopback ports with the test limits; returns once both transports are ready."""
    http_port, grpc_port = free_port(), free_port()
    env = dict(os.environ, GRASPD_MAX_LIST_POINTS=str(TEST_MAX_LIST_POINTS), PYTHONPATH=str(REPO_ROOT))
    command = _graspd_command() + [
        "serve",
        "--host", "127.0.0.1",
        "--http-port", str(http_port),
        "--grpc-port", str(grpc_port),
        "--max-points", str(TEST_MAX_POINTS),
        "--max-body-bytes", str(TEST_MAX_BODY_BYTES),
        "--log-level", "warning",
    ]  # fmt: skip
    with open(log_path, "wb") as log_file:
        process = subprocess.Popen(command, cwd=REPO_ROOT, env=env, stdout=log_file, stderr=subprocess.STDOUT)
    running = Server(f"http://127.0.0.1:{http_port}", f"127.0.0.1:{grpc_port}", process, log_path)
    try:
        _wait_ready(running, time.monotonic() + READY_TIMEOUT_S)
    except BaseException:
        stop_server(running)
        raise
    return running


def stop_server(server: Server) -> None:
    server.process.terminate()
    try:
        server.process.wait(timeout=15)
    except subprocess.TimeoutExpired:
        server.process.kill()
        server.process.wait(timeout=5)
