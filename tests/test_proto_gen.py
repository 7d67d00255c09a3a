"""The committed generated modules are exactly what ``python -m service.proto.generate`` writes."""

from __future__ import annotations

from pathlib import Path

import pytest

from service.proto import generate as proto_gen
from service.proto import graspd_pb2, graspd_pb2_grpc


def test_committed_generated_code_matches_the_proto(tmp_path: Path) -> None:
    pytest.importorskip("grpc_tools", reason="grpcio-tools (dev extra) is not installed")
    written = proto_gen.generate(tmp_path)
    assert sorted(p.name for p in written) == sorted(proto_gen.GENERATED)
    for path in written:
        committed = proto_gen.DEFAULT_OUT / path.name
        assert committed.read_text() == path.read_text(), f"{committed} is stale: run `make proto` and commit"


def test_generated_modules_import_from_the_package() -> None:
    assert graspd_pb2.DESCRIPTOR.package == "graspd.v1"
    assert graspd_pb2.DESCRIPTOR.name == "graspd/v1/graspd.proto"
    assert hasattr(graspd_pb2_grpc, "GraspPlannerStub")
