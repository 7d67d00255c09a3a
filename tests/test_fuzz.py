"""Fuzzing the live server: schemathesis over the OpenAPI schema (REST) and random bytes into gRPC ``Plan``.

Bounded: a fixed number of generated cases each (``MAX_EXAMPLES``, ``GRPC_CASES``),
against the session's ``graspd serve`` on loopback. The property is the same on
both transports: no 5xx / INTERNAL, no crash, the server still plans afterwards.
"""

from __future__ import annotations

import grpc
import httpx
import numpy as np
import pytest
import schemathesis
from hypothesis import HealthCheck, given, settings
from loopback import plan_request_mutations, table_scene
from schemathesis.checks import not_a_server_error
from schemathesis.core.result import Err, Ok

from client.graspd_client import GrpcClient, PlanError, RestClient

MAX_EXAMPLES = 40
GRPC_CASES = 300


def test_rest_schema_fuzz_gives_no_server_error(server) -> None:
    # schemathesis' own pytest integration (from_fixture) does not work with this pytest; drive hypothesis directly.
    schema = schemathesis.openapi.from_url(f"{server.http_url}/openapi.json")
    results = list(schema.get_all_operations())
    assert not [result.err() for result in results if isinstance(result, Err)], (
        "the OpenAPI schema has invalid operations"
    )
    operations = [result.ok() for result in results if isinstance(result, Ok)]
    assert {op.path for op in operations} >= {"/v1/plan", "/healthz", "/readyz", "/metrics"}
    for operation in operations:

        @given(case=operation.as_strategy())
        @settings(
            max_examples=MAX_EXAMPLES,
            deadline=None,
            suppress_health_check=list(HealthCheck),
            derandomize=True,
            database=None,
        )
        def fuzz(case) -> None:
            case.call_and_validate(checks=[not_a_server_error], timeout=30)

        fuzz()
    assert httpx.get(f"{server.http_url}/readyz").status_code == 200


def test_random_bytes_into_grpc_plan_give_no_internal_error(server) -> None:
    with GrpcClient(server.grpc_target) as client:
        valid = client.request(table_scene()[:2000], {"seed": 1}).SerializeToString()
        raw_plan: grpc.UnaryUnaryMultiCallable[bytes, bytes] = client.channel.unary_unary(
            "/graspd.v1.GraspPlanner/Plan", request_serializer=None, response_deserializer=None
        )
        codes: dict[str, int] = {}
        for data in plan_request_mutations(np.random.default_rng(0), valid, GRPC_CASES):
            try:
                raw_plan(data, timeout=30)
                code = "OK"
            except grpc.RpcError as exc:
                code = exc.code().name
                assert "Traceback" not in (exc.details() or "")
            codes[code] = codes.get(code, 0) + 1
            assert code not in ("INTERNAL", "UNKNOWN", "UNAVAILABLE", "DATA_LOSS"), (code, data[:64])
        assert codes.get("INVALID_ARGUMENT", 0) > 0
        assert client.plan(table_scene())["grasps"]  # still serving
    assert httpx.get(f"{server.http_url}/healthz").status_code == 200


def test_what_the_fuzzing_found_is_a_clear_400(server) -> None:
    """Regressions: one stray far point (Open3D's int32 voxel index overflowed: INTERNAL), and a
    microscopic voxel_size (the completion's memory grows as 1/voxel_size^2: OOM-killed server)."""
    far = table_scene().copy()
    far[0] = (1e20, 0.0, 0.0)
    with RestClient(server.http_url) as rest, GrpcClient(server.grpc_target) as grpc_client:
        for client in (rest, grpc_client):
            with pytest.raises(PlanError) as error:
                client.plan(far)
            assert (
                error.value.code == "INVALID_ARGUMENT"
                and error.value.field == "cloud.points"
                and "workspace option" in error.value.message
            )
            with pytest.raises(PlanError) as error:
                client.plan(table_scene(), {"voxel_size": 1e-6})
            assert error.value.code == "INVALID_ARGUMENT" and error.value.field == "options.voxel_size"
            assert client.plan(table_scene(), {"voxel_size": 0.0})["grasps"]  # 0 = no downsampling, still fine
