"""Shared fixtures: one real ``graspd serve`` on loopback for the transport tests.

The server runs as a subprocess of the real console script (``graspd``, or
``python -m client.cli`` when the script is not installed) on free ports of
127.0.0.1, with small limits (``loopback.TEST_*``) so the limit errors are cheap
to trigger. Waits are bounded; a server that dies or never gets ready fails the
tests with its log.
"""

from __future__ import annotations

import numpy as np
import pytest
from loopback import Server, start_server, stop_server, table_scene

from client.graspd_client import GrpcClient, RestClient


@pytest.fixture(scope="session")
def server(tmp_path_factory: pytest.TempPathFactory):
    running = start_server(tmp_path_factory.mktemp("graspd") / "serve.log")
    try:
        yield running
    finally:
        stop_server(running)


@pytest.fixture(scope="session")
def scene_points() -> np.ndarray:
    return table_scene()


@pytest.fixture()
def rest_client(server: Server):
    with RestClient(server.http_url, timeout=30.0) as client:
        yield client


@pytest.fixture()
def grpc_client(server: Server):
    with GrpcClient(server.grpc_target, timeout=30.0) as client:
        yield client
