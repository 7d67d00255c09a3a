"""Helpers for the loopback tests: the test scene, the test server's limits, starting ``graspd serve``,
and the mutated gRPC requests of the fuzz test.

Imported by ``conftest.py``, the test modules (pytest puts ``tests/`` on sys.path) and
``scripts/fuzz.py``.
"""

from __future__ import annotations

from collections.abc import Iterator
from pathlib import Path

import numpy as np

from client.local_server import LocalServer

# Limits the test server runs with.
TEST_MAX_POINTS = 20_000
TEST_MAX_BODY_BYTES = 1 << 20  # 1 MiB: also the gRPC max message size
TEST_MAX_LIST_POINTS = 8_000
READY_TIMEOUT_S = 90.0
# A plan of the standard synthetic view that takes long on purpose (dense voxels, many
# seeds, the analytic scorer so that no model's cost enters). Tests that need a replica
# busy for seconds (timeouts, overload, retries, a grace period) send it. The compiled
# sampler had made 400 seeds x 16 orientations too quick to outlast a 2 s timeout.
SLOW_PLAN = {"voxel_size": 0.002, "sampling": {"seeds_per_object": 2000, "orientations": 32}, "scorer": "analytic"}


def _box_surface(
    center: tuple[float, float, float], size: tuple[float, float, float], step: float = 0.004
) -> np.ndarray:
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


Server = LocalServer  # what the fixtures hand out: .http_url, .grpc_target, .process, .log()


def start_server(log_path: Path) -> LocalServer:
    """``graspd serve`` on two free loopback ports with the test limits; returns once both transports are ready."""
    return LocalServer(
        log_path,
        extra_args=[
            "--max-points",
            str(TEST_MAX_POINTS),
            "--max-body-bytes",
            str(TEST_MAX_BODY_BYTES),
            "--log-level",
            "warning",
        ],
        env={"GRASPD_MAX_LIST_POINTS": str(TEST_MAX_LIST_POINTS)},
        ready_timeout_s=READY_TIMEOUT_S,
    ).start()


def stop_server(server: LocalServer) -> None:
    server.stop()


def plan_request_mutations(rng: np.random.Generator, valid: bytes, cases: int) -> Iterator[bytes]:
    """``cases`` corrupted copies of a serialised valid request, in turn: random bytes,
    truncations, bit flips, and protobuf-looking junk in field 1 (the cloud)."""
    for i in range(cases):
        kind = i % 4
        if kind == 0:
            yield rng.bytes(int(rng.integers(0, 2000)))
        elif kind == 1:
            yield valid[: int(rng.integers(0, len(valid)))]
        elif kind == 2:
            data = bytearray(valid)
            for _ in range(int(rng.integers(1, 20))):
                data[int(rng.integers(0, len(data)))] ^= 1 << int(rng.integers(0, 8))
            yield bytes(data)
        else:  # field 1 (cloud), length-delimited, with random content
            body = rng.bytes(int(rng.integers(0, 500)))
            yield b"\x0a" + bytes([len(body) & 0x7F]) + body
