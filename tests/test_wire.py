"""In-process tests of the edges: cloud decoding, wire <-> domain conversion, settings, CLI.

The contract itself (proto <-> REST schema <-> params, defaults, error paths) is tests/test_contract.py.
"""

from __future__ import annotations

import argparse
import dataclasses
import io
import struct

import numpy as np
import pytest
from google.protobuf import json_format

from client import cli
from service.core import cloud_io
from service.core.errors import InvalidArgument, ResourceExhausted
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import PlanOptions
from service.proto import graspd_pb2 as pb
from service.serving import cli as serve_cli
from service.serving.rest import schema as rest_schema
from service.serving.settings import Settings, settings_from
from service.serving.wire import request_to_domain as proto_request_to_domain

POINTS = np.random.default_rng(0).uniform(-1, 1, (40, 3)).astype("<f4")
RGB = np.random.default_rng(1).integers(0, 256, (40, 3)).astype(np.uint8)


# cloud_io ----------------------------------------------------------------------------
@pytest.mark.parametrize("binary", [True, False], ids=["binary", "ascii"])
def test_ply_and_pcd_round_trip(binary: bool) -> None:
    for data in (cloud_io.write_ply(POINTS, binary), cloud_io.write_pcd(POINTS, binary)):
        np.testing.assert_array_equal(cloud_io.decode_file(data).points, POINTS)


def test_ply_with_colour_faces_and_big_endian() -> None:
    vertex = np.zeros(
        len(POINTS), dtype=[("x", ">f4"), ("y", ">f4"), ("z", ">f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1")]
    )
    vertex["x"], vertex["y"], vertex["z"] = POINTS.T
    vertex["red"], vertex["green"], vertex["blue"] = RGB.T
    header = (
        "ply\nformat binary_big_endian 1.0\ncomment made by a test\nelement vertex 40\n"
        "property float x\nproperty float y\nproperty float z\n"
        "property uchar red\nproperty uchar green\nproperty uchar blue\n"
        "element face 1\nproperty list uchar int vertex_indices\nend_header\n"
    )
    decoded = cloud_io.read_ply(header.encode() + vertex.tobytes() + b"\x03" + struct.pack(">3i", 0, 1, 2))
    np.testing.assert_array_equal(decoded.points, POINTS)
    np.testing.assert_array_equal(decoded.rgb, RGB)


def test_pcd_binary_with_packed_rgb() -> None:
    packed = (RGB[:, 0].astype("<u4") << 16) | (RGB[:, 1].astype("<u4") << 8) | RGB[:, 2].astype("<u4")
    table = np.zeros(len(POINTS), dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgb", "<f4")])
    table["x"], table["y"], table["z"] = POINTS.T
    table["rgb"] = packed.view("<f4")
    header = (
        "VERSION .7\nFIELDS x y z rgb\nSIZE 4 4 4 4\nTYPE F F F F\nCOUNT 1 1 1 1\n"
        "WIDTH 40\nHEIGHT 1\nPOINTS 40\nDATA binary\n"
    )
    decoded = cloud_io.read_pcd(header.encode() + table.tobytes())
    np.testing.assert_array_equal(decoded.points, POINTS)
    np.testing.assert_array_equal(decoded.rgb, RGB)


@pytest.mark.parametrize(
    "data, text",
    [
        (b"VERSION .7\nFIELDS x y\nSIZE 4 4\nTYPE F F\nCOUNT 1 1\nPOINTS 1\nDATA ascii\n1 2\n", "must include x, y, z"),
        (
            b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 5\nDATA binary\n" + b"\0" * 12,
            "header needs 60",
        ),
        (
            b"VERSION .7\nFIELDS x y z\nSIZE 4 4 4\nTYPE F F F\nCOUNT 1 1 1\nPOINTS 1\nDATA binary_compressed\n",
            "not supported",
        ),
        (b"VERSION .7\nFIELDS x y z\nPOINTS 2\nDATA ascii\n1 2 3\n", "1 point lines, header says 2"),
        (b"FIELDS x y z\n", "no 'DATA' header line"),
    ],
)
def test_malformed_pcd_names_the_field(data: bytes, text: str) -> None:
    with pytest.raises(InvalidArgument) as error:
        cloud_io.decode_file(data, field="file")
    assert error.value.field == "file" and text in error.value.message


def test_raw_bytes_lists_and_npy() -> None:
    np.testing.assert_array_equal(cloud_io.points_from_bytes(POINTS.tobytes()), POINTS)
    with pytest.raises(InvalidArgument, match="not a multiple of 12"):
        cloud_io.points_from_bytes(b"\0" * 25)
    with pytest.raises(InvalidArgument, match="empty"):
        cloud_io.points_from_bytes(b"")
    np.testing.assert_array_equal(cloud_io.points_from_list(POINTS.astype(float).tolist(), 100), POINTS)
    with pytest.raises(ResourceExhausted, match="limit of 10"):
        cloud_io.points_from_list([[0, 0, 0]] * 11, 10)
    buffer = io.BytesIO()
    np.save(buffer, np.array([{"a": 1}], dtype=object), allow_pickle=True)
    with pytest.raises(InvalidArgument, match="cannot read .npy"):
        cloud_io.points_from_npy(buffer.getvalue())
    with pytest.raises(InvalidArgument, match="3 per point"):
        cloud_io.rgb_from_bytes(b"\0" * 5, 2)


# Conversion --------------------------------------------------------------------------
def test_unset_options_mean_the_params_defaults() -> None:
    request = pb.PlanRequest(cloud=pb.PointCloud(points=POINTS.tobytes()))
    _, _, options = proto_request_to_domain(request)
    assert options == PlanOptions()
    rest = rest_schema.PlanRequest.model_validate({"cloud": {"points": POINTS.astype(float).tolist()}})
    _, _, rest_options = rest_schema.request_to_domain(rest, max_list_points=100)
    assert rest_options == PlanOptions()


def test_set_options_reach_the_domain_identically_from_both_wires() -> None:
    wire = {
        "workspace": {"lower": {"x": -1, "y": -1, "z": -0.1}, "upper": {"x": 1, "y": 1, "z": 1}},
        "voxel_size": 0.003,
        "gripper": {"preset": "baxter_electric", "geometry": {"max_width": 0.08}},
        "grasps_per_object": 2,
        "max_grasps": 9,
        "friction_grid": [0.2, 0.4, 0.8],
        "metric_weights": [1, 0, 0, 0, 1],
        "seed": 42,
        "filter": {"outlier_radius": 0.02},
        "segmentation": {"method": "dbscan", "dbscan_eps": 0.02},
        "sampling": {"orientations": 4},
        "scoring": {"nms_distance": 0.03},
    }
    request = pb.PlanRequest(cloud=pb.PointCloud(points=POINTS.tobytes(), frame="camera"))
    json_format.ParseDict(wire, request.options)
    _, _, from_proto = proto_request_to_domain(request)
    rest = rest_schema.PlanRequest.model_validate(
        {"cloud": {"points": POINTS.astype(float).tolist(), "frame": "camera"}, "options": wire}
    )
    _, _, from_rest = rest_schema.request_to_domain(rest, max_list_points=100)
    assert from_proto == from_rest
    assert from_proto.frame == "camera" and from_proto.seed == 42
    assert from_proto.filter.workspace is not None
    assert from_proto.filter.workspace.lower == (-1.0, -1.0, -0.1) and from_proto.filter.voxel_size == 0.003
    assert from_proto.filter.outlier_radius == 0.02
    assert from_proto.segment.method == "dbscan" and from_proto.segment.dbscan_eps == 0.02
    assert from_proto.sample.orientations == 4
    assert from_proto.score.friction_grid == (0.2, 0.4, 0.8) and from_proto.score.weights == (1, 0, 0, 0, 1)
    assert (
        from_proto.score.grasps_per_object == 2
        and from_proto.score.max_grasps == 9
        and from_proto.score.nms_distance == 0.03
    )
    assert from_proto.gripper.max_width == 0.08 and from_proto.gripper.min_width == BAXTER_ELECTRIC.min_width


def test_camera_pose_quaternion_order_is_xyzw() -> None:
    request = pb.PlanRequest(
        cloud=pb.PointCloud(
            points=POINTS.tobytes(),
            camera_pose=pb.Pose(
                position=pb.Vec3(x=0.1, y=0.2, z=1.0), orientation=pb.Quaternion(x=1.0, y=0.0, z=0.0, w=0.0)
            ),
        )
    )
    _, _, options = proto_request_to_domain(request)
    assert options.camera_pose is not None
    np.testing.assert_allclose(options.camera_pose.as_matrix()[:3, :3], np.diag([1.0, -1.0, -1.0]), atol=1e-12)
    np.testing.assert_allclose(options.camera_pose.translation, [0.1, 0.2, 1.0])


# Settings and CLI --------------------------------------------------------------------
def test_settings_flags_over_env_over_defaults() -> None:
    env = {"GRASPD_HTTP_PORT": "9000", "GRASPD_MAX_POINTS": "123", "GRASPD_HOST": "127.0.0.1"}
    args = argparse.Namespace(http_port=None, grpc_port=7000, max_points=None, host=None)
    settings = settings_from(args, env)
    assert (settings.host, settings.http_port, settings.grpc_port) == ("127.0.0.1", 9000, 7000)
    assert settings.limits.max_points == 123
    assert settings.grpc_max_message_bytes == settings.limits.max_body_bytes == Settings().limits.max_body_bytes
    assert settings_from(None, {}) == Settings()
    with pytest.raises(ValueError, match="GRASPD_GRPC_PORT"):
        settings_from(None, {"GRASPD_GRPC_PORT": "many"})
    with pytest.raises(dataclasses.FrozenInstanceError):
        settings.http_port = 1  # type: ignore[misc]


def test_cli_parses_serve_and_dispatches_every_subcommand(capsys: pytest.CaptureFixture[str]) -> None:
    args = serve_cli.build_parser().parse_args(["--host", "127.0.0.1", "--http-port", "1", "--grpc-port", "2"])
    assert (args.host, args.http_port, args.grpc_port) == ("127.0.0.1", 1, 2)
    # Each subcommand's own parser takes the rest of the line: its --help names it.
    for argv, prog in (
        (["serve", "--help"], "graspd serve"),
        (["plan", "--help"], "graspd plan"),
        (["bench", "latency", "--help"], "graspd bench latency"),
        (["bench", "load", "--help"], "graspd bench load"),
        (["bench", "sim", "--help"], "graspd bench sim"),
    ):
        with pytest.raises(SystemExit) as exit_info:
            cli.main(argv)
        assert exit_info.value.code == 0, argv
        assert f"usage: {prog}" in capsys.readouterr().out, argv
    assert cli.main(["--version"]) == 0 and "graspd" in capsys.readouterr().out
    assert cli.main(["bench"]) == 2 and cli.main(["nonsense"]) == 2
