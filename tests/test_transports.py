"""REST and gRPC end to end against a real ``graspd serve`` on loopback (see conftest.py).

No mocks: every request goes over a socket to the subprocess server.
"""

from __future__ import annotations

import base64
import io
import math
from typing import Any

import grpc
import httpx
import numpy as np
import pytest
from google.protobuf import json_format
from loopback import TEST_MAX_BODY_BYTES, TEST_MAX_LIST_POINTS, TEST_MAX_POINTS, table_scene
from scipy.spatial.transform import Rotation

from client.graspd_client import PlanError, RestClient, normalize_options
from service.core.cloud_io import write_pcd, write_ply
from service.core.params import METRIC_NAMES
from service.proto import graspd_pb2, graspd_pb2_grpc
from service.serving.rest.schema import PlanResponse

OPTIONS: dict[str, Any] = {
    "voxel_size": 0.004,
    "grasps_per_object": 3,
    "max_grasps": 6,
    "seed": 7,
    "gripper": {"preset": "baxter_electric"},
    "workspace": {"lower": [-0.4, -0.4, -0.05], "upper": [0.4, 0.4, 0.5]},
    "segmentation": {"method": "dbscan"},
}
HTTP_STATUS = {"INVALID_ARGUMENT": 400, "RESOURCE_EXHAUSTED": 413}
FLOAT_TOL = 1e-5  # float32 tolerance on metre-scale values


def assert_close(a, b, path: str = "") -> None:
    """Deep comparison of two response dicts; floats within FLOAT_TOL."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and set(a) == set(b), f"{path}: keys {sorted(a)} != {sorted(b)}"
        for key in a:
            assert_close(a[key], b[key], f"{path}.{key}")
    elif isinstance(a, list):
        assert isinstance(b, list) and len(a) == len(b), f"{path}: lengths {len(a)} != {len(b)}"
        for i, (x, y) in enumerate(zip(a, b)):
            assert_close(x, y, f"{path}[{i}]")
    elif isinstance(a, float) or isinstance(b, float):
        assert math.isclose(float(a), float(b), abs_tol=FLOAT_TOL), f"{path}: {a} != {b}"
    else:
        assert a == b, f"{path}: {a!r} != {b!r}"


def comparable(response: dict) -> dict:
    """A plan minus what legitimately differs between two calls (timings)."""
    return {key: value for key, value in response.items() if key != "timings_ms"}


@pytest.fixture(scope="module")
def reference_plan(server, scene_points) -> dict:
    with RestClient(server.http_url) as client:
        return client.plan(scene_points, OPTIONS)


# Health, readiness, docs -------------------------------------------------------------
def test_liveness_readiness_and_grpc_health(server, grpc_client) -> None:
    assert httpx.get(f"{server.http_url}/healthz").json() == {"status": "ok"}
    assert httpx.get(f"{server.http_url}/readyz").status_code == 200
    assert grpc_client.health("") == "SERVING"
    assert grpc_client.health("graspd.v1.GraspPlanner") == "SERVING"


def test_docs_and_openapi_served(server) -> None:
    docs = httpx.get(f"{server.http_url}/docs")
    assert docs.status_code == 200 and "swagger" in docs.text.lower()
    spec = httpx.get(f"{server.http_url}/openapi.json").json()
    plan_op = spec["paths"]["/v1/plan"]["post"]
    assert {
        "application/json",
        "application/octet-stream",
        "application/x-ply",
        "application/x-pcd",
        "multipart/form-data",
    } <= set(plan_op["requestBody"]["content"])
    schemas = spec["components"]["schemas"]
    assert {"cloud", "options"} <= set(schemas["PlanRequest"]["properties"])
    assert {"points", "rgb", "frame", "camera_pose"} <= set(schemas["PointCloud"]["properties"])
    assert {"grasps", "objects", "support_plane", "timings_ms", "counts", "versions"} <= set(
        schemas["PlanResponse"]["properties"]
    )


# Plans -------------------------------------------------------------------------------
def test_plan_response_shape_and_conventions(reference_plan) -> None:
    PlanResponse.model_validate(reference_plan)
    plan = reference_plan
    assert plan["frame"] == "base"
    assert len(plan["objects"]) == 2
    for obj in plan["objects"]:
        assert obj["point_count"] > 0
        assert 0.0 <= obj["support_height"] < obj["top_height"] < 0.1
        rotation = np.array(obj["box"]["rotation"]).reshape(3, 3)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
    normal = np.array([plan["support_plane"][k] for k in "abc"])
    assert normal[2] > 0.99  # points up, table at z = 0
    assert {"filter", "plane", "segment", "sample", "score", "total"} <= set(plan["timings_ms"])
    assert plan["counts"]["input"] == plan["counts"]["finite"]
    assert "graspd" in plan["versions"]
    assert len(plan["grasps"]) <= OPTIONS["max_grasps"]
    scores = [g["score"] for g in plan["grasps"]]
    assert scores == sorted(scores, reverse=True)
    ids = {obj["id"] for obj in plan["objects"]}
    for grasp in plan["grasps"]:
        rotation = np.array(grasp["rotation"]).reshape(3, 3)
        np.testing.assert_allclose(rotation @ rotation.T, np.eye(3), atol=1e-6)
        np.testing.assert_allclose(rotation[:, 0], [grasp["approach"][k] for k in "xyz"], atol=1e-9)
        np.testing.assert_allclose(rotation[:, 1], [grasp["closing"][k] for k in "xyz"], atol=1e-9)

        quat = [grasp["orientation"][k] for k in "xyzw"]
        np.testing.assert_allclose(Rotation.from_quat(quat).as_matrix(), rotation, atol=1e-6)
        assert 0.0 <= grasp["score"] <= 1.0
        assert 0 <= grasp["quality_class"] <= 5
        assert set(grasp["metrics"]) == set(METRIC_NAMES)
        assert grasp["object_id"] in ids
        assert len(grasp["contacts"]) == 2


def test_rest_and_grpc_give_the_same_plan(reference_plan, grpc_client, rest_client, scene_points) -> None:
    over_grpc = grpc_client.plan(scene_points, OPTIONS)
    assert_close(comparable(reference_plan), comparable(over_grpc))
    # And the defaults (no options at all) agree too.
    assert_close(comparable(rest_client.plan(scene_points)), comparable(grpc_client.plan(scene_points)))


def _npy(points: np.ndarray, dtype: str = "<f4") -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, points.astype(dtype))
    return buffer.getvalue()


@pytest.mark.parametrize(
    "form",
    [
        "json_lists",
        "npy_float32_raw",
        "npy_float64_multipart",
        "ply_binary_raw",
        "ply_ascii_multipart",
        "pcd_binary_raw",
        "pcd_ascii_multipart",
    ],
)
def test_every_input_form_gives_the_same_plan(form, server, rest_client, scene_points, reference_plan) -> None:
    if form == "json_lists":
        body = {"cloud": {"points": scene_points.astype(float).tolist()}, "options": rest_client_options()}
        response = httpx.post(f"{server.http_url}/v1/plan", json=body, timeout=30)
        assert response.status_code == 200, response.text
        result = response.json()
    else:
        kind, encoding, how = form.split("_")
        data = {
            ("npy", "float32"): lambda: _npy(scene_points),
            ("npy", "float64"): lambda: _npy(scene_points, "<f8"),
            ("ply", "binary"): lambda: write_ply(scene_points, binary=True),
            ("ply", "ascii"): lambda: write_ply(scene_points, binary=False),
            ("pcd", "binary"): lambda: write_pcd(scene_points, binary=True),
            ("pcd", "ascii"): lambda: write_pcd(scene_points, binary=False),
        }[(kind, encoding)]()
        content_type = {"npy": "application/octet-stream", "ply": "application/x-ply", "pcd": "application/x-pcd"}[kind]
        result = rest_client.plan_file(
            data, content_type, OPTIONS, multipart=(how == "multipart"), filename=f"cloud.{kind}"
        )
    assert_close(comparable(reference_plan), comparable(result))


def rest_client_options() -> dict:
    return normalize_options(OPTIONS)


def test_camera_frame_and_pose_are_accepted(rest_client, grpc_client, scene_points) -> None:
    pose = {"position": [0.0, 0.0, 1.0], "orientation": [1.0, 0.0, 0.0, 0.0]}  # looking down
    over_rest = rest_client.plan(scene_points, OPTIONS, frame="table", camera_pose=pose)
    over_grpc = grpc_client.plan(scene_points, OPTIONS, frame="table", camera_pose=pose)
    assert over_rest["frame"] == over_grpc["frame"] == "table"
    assert_close(comparable(over_rest), comparable(over_grpc))


# Bad input, both transports ----------------------------------------------------------
def _rest_call(server, points: bytes, options: dict | None = None, cloud: dict | None = None) -> tuple[str, int, str]:
    body = {"cloud": {"points": base64.b64encode(points).decode(), **(cloud or {})}}
    if options is not None:
        body["options"] = rest_options(options)
    response = httpx.post(f"{server.http_url}/v1/plan", json=body, timeout=30)
    payload = response.json()
    if response.status_code == 200:
        return "OK", 200, ""
    assert set(payload) == {"code", "field", "message", "detail"}
    assert "Traceback" not in payload["detail"]
    return payload["code"], response.status_code, payload["detail"]


def rest_options(options: dict) -> dict:
    return normalize_options(options)


def _grpc_call(server, points: bytes, options: dict | None = None, cloud: dict | None = None) -> tuple[str, int, str]:
    request = graspd_pb2.PlanRequest(cloud=graspd_pb2.PointCloud(points=points))
    if cloud:
        json_format.ParseDict(cloud, request.cloud)
    json_format.ParseDict(rest_options(options or {}), request.options)
    with grpc.insecure_channel(server.grpc_target, options=[("grpc.max_send_message_length", 64 << 20)]) as channel:
        try:
            graspd_pb2_grpc.GraspPlannerStub(channel).Plan(request, timeout=30)
        except grpc.RpcError as exc:
            assert "Traceback" not in (exc.details() or "")
            return exc.code().name, 0, exc.details() or ""
    return "OK", 0, ""


def _f32(points: np.ndarray) -> bytes:
    return np.asarray(points, dtype="<f4").tobytes()


def _bad_cases() -> dict[str, tuple]:
    """name -> (points bytes, options, cloud extras, expected code, text the detail must contain)."""
    good = _f32(table_scene())
    rng = np.random.default_rng(0)
    return {
        "empty_cloud": (b"", None, None, "INVALID_ARGUMENT", "cloud.points: the cloud is empty"),
        "byte_length_not_multiple_of_12": (
            good[:-1],
            None,
            None,
            "INVALID_ARGUMENT",
            f"cloud.points: {len(good) - 1} bytes is not a multiple of 12",
        ),
        "nan_only": (
            _f32(np.full((500, 3), np.nan)),
            None,
            None,
            "INVALID_ARGUMENT",
            "cloud.points: 0 finite points among 500",
        ),
        "all_outside_workspace": (
            good,
            {"workspace": {"lower": [5, 5, 5], "upper": [6, 6, 6]}},
            None,
            "INVALID_ARGUMENT",
            "options.workspace: 0 finite points after cropping",
        ),
        "too_many_points": (
            _f32(rng.uniform(-0.3, 0.3, (TEST_MAX_POINTS + 1, 3))),
            None,
            None,
            "RESOURCE_EXHAUSTED",
            f"cloud.points: {TEST_MAX_POINTS + 1} points is more than the limit of {TEST_MAX_POINTS}",
        ),
        "unknown_gripper_preset": (
            good,
            {"gripper": {"preset": "robotiq_9000"}},
            None,
            "INVALID_ARGUMENT",
            "options.gripper.preset: unknown gripper 'robotiq_9000'",
        ),
        "negative_voxel": (
            good,
            {"voxel_size": -0.01},
            None,
            "INVALID_ARGUMENT",
            "options.voxel_size: must be in [0.0, 0.1]",
        ),
        "friction_grid_not_increasing": (
            good,
            {"friction_grid": [0.5, 0.3, 0.9]},
            None,
            "INVALID_ARGUMENT",
            "options.friction_grid: must be strictly increasing",
        ),
        "weights_wrong_length": (
            good,
            {"metric_weights": [0.5, 0.5]},
            None,
            "INVALID_ARGUMENT",
            "options.metric_weights: must be 5 non-negative numbers",
        ),
        "unknown_segmentation_method": (
            good,
            {"segmentation": {"method": "kmeans"}},
            None,
            "INVALID_ARGUMENT",
            "options.segmentation.method: must be 'convexity' or 'dbscan'",
        ),
        "zero_grasps_per_object": (
            good,
            {"grasps_per_object": 0},
            None,
            "INVALID_ARGUMENT",
            "options.grasps_per_object: must be in [1, 1000]",
        ),
        "gripper_geometry_inverted": (
            good,
            {"gripper": {"geometry": {"min_width": 0.09, "max_width": 0.05}}},
            None,
            "INVALID_ARGUMENT",
            "options.gripper.geometry.min_width: must be < max_width",
        ),
        "camera_pose_not_unit": (
            good,
            None,
            {"camera_pose": {"orientation": {"x": 0, "y": 0, "z": 0, "w": 0}}},
            "INVALID_ARGUMENT",
            "cloud.camera_pose.orientation: must be a unit quaternion",
        ),
        "rgb_wrong_length": (
            good,
            None,
            {"rgb": base64.b64encode(b"\x01\x02").decode()},
            "INVALID_ARGUMENT",
            "cloud.rgb: 2 bytes, expected 3 per point",
        ),
    }


BAD_CASES = _bad_cases()


@pytest.mark.parametrize("transport", ["rest", "grpc"])
@pytest.mark.parametrize("case", sorted(BAD_CASES))
def test_bad_input_is_a_clear_error_and_the_next_request_is_fine(case, transport, server, scene_points) -> None:
    points, options, cloud, code, text = BAD_CASES[case]
    call = _rest_call if transport == "rest" else _grpc_call
    got_code, http_status, detail = call(server, points, options, cloud)
    assert got_code == code, detail
    assert text in detail
    if transport == "rest":
        assert http_status == HTTP_STATUS[code]
    assert call(server, _f32(scene_points), {"seed": 1})[0] == "OK"


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_oversize_body_is_refused_and_the_next_request_is_fine(transport, server, scene_points) -> None:
    huge = _f32(np.zeros((TEST_MAX_BODY_BYTES // 12 + 1000, 3)))
    if transport == "rest":
        response = httpx.post(
            f"{server.http_url}/v1/plan",
            content=_npy(np.zeros((TEST_MAX_BODY_BYTES // 12 + 10, 3))),
            headers={"content-type": "application/octet-stream"},
            timeout=30,
        )
        assert response.status_code == 413
        assert response.json()["field"] == "body"
        assert f"limit of {TEST_MAX_BODY_BYTES} bytes" in response.json()["detail"]
        code, status, _ = _rest_call(server, huge)
        assert (code, status) == ("RESOURCE_EXHAUSTED", 413)

        def chunked():  # no Content-Length: counted while streaming
            for _ in range(TEST_MAX_BODY_BYTES // 10_000 + 2):
                yield b"\0" * 10_000

        with httpx.Client(base_url=server.http_url, timeout=30) as keep_alive:
            response = keep_alive.post(
                "/v1/plan", content=chunked(), headers={"content-type": "application/octet-stream"}
            )
            assert response.status_code == 413 and response.json()["field"] == "body"
            assert (
                keep_alive.post(
                    "/v1/plan", content=_npy(scene_points), headers={"content-type": "application/octet-stream"}
                ).status_code
                == 200
            )
    else:
        code, _, detail = _grpc_call(server, huge)
        assert code == "RESOURCE_EXHAUSTED"
        assert str(TEST_MAX_BODY_BYTES) in detail
    call = _rest_call if transport == "rest" else _grpc_call
    assert call(server, _f32(scene_points))[0] == "OK"


# REST-only input errors --------------------------------------------------------------
XYZ_PROPERTIES = b"property float x\nproperty float y\nproperty float z\nend_header\n"
MALFORMED_PLY = {
    "no_end_header": b"ply\nformat ascii 1.0\nelement vertex 3\nproperty float x\n",
    "no_vertex_element": b"ply\nformat ascii 1.0\nend_header\n",
    "truncated_binary": b"ply\nformat binary_little_endian 1.0\nelement vertex 10\n" + XYZ_PROPERTIES + b"\0" * 20,
    "bad_ascii_values": b"ply\nformat ascii 1.0\nelement vertex 2\n" + XYZ_PROPERTIES + b"1 2 3\n4 five 6\n",
    "unknown_type": b"ply\nformat ascii 1.0\nelement vertex 1\nproperty quaternion x\nend_header\n1\n",
}


@pytest.mark.parametrize("multipart", [False, True], ids=["raw", "multipart"])
@pytest.mark.parametrize("case", sorted(MALFORMED_PLY))
def test_malformed_ply_is_a_400_naming_the_field(case, multipart, rest_client, scene_points) -> None:
    with pytest.raises(PlanError) as error:
        rest_client.plan_file(MALFORMED_PLY[case], "application/x-ply", multipart=multipart, filename="bad.ply")
    assert error.value.http_status == 400
    assert error.value.code == "INVALID_ARGUMENT"
    assert error.value.field == ("file" if multipart else "body")
    assert "PLY" in error.value.message
    assert rest_client.plan(scene_points)["objects"]


@pytest.mark.parametrize(
    "name, request_kwargs, status, field",
    [
        (
            "list_over_cap",
            {"json": {"cloud": {"points": [[0.0, 0.0, 0.0]] * (TEST_MAX_LIST_POINTS + 1)}}},
            413,
            "cloud.points",
        ),
        ("list_not_triples", {"json": {"cloud": {"points": [[0.0, 0.0]]}}}, 400, "cloud.points"),
        ("points_wrong_type", {"json": {"cloud": {"points": 5}}}, 400, "cloud.points"),
        ("bad_base64", {"json": {"cloud": {"points": "not base64!"}}}, 400, "cloud.points"),
        ("missing_cloud", {"json": {"options": {}}}, 400, "cloud"),
        (
            "unknown_option",
            {"json": {"cloud": {"points": ""}, "options": {"voxle_size": 0.1}}},
            400,
            "options.voxle_size",
        ),
        (
            "option_wrong_type",
            {"json": {"cloud": {"points": ""}, "options": {"voxel_size": "big"}}},
            400,
            "options.voxel_size",
        ),
        ("not_json", {"content": b"{nope", "headers": {"content-type": "application/json"}}, 400, "body"),
        ("unsupported_content_type", {"content": b"x", "headers": {"content-type": "image/jpeg"}}, 400, "content-type"),
        (
            "bad_options_query",
            {
                "content": b"x",
                "headers": {"content-type": "application/x-ply"},
                "params": {"options": '{"voxel_size": []}'},
            },
            400,
            "options.voxel_size",
        ),
        ("npy_wrong_shape", {"content": b"", "headers": {"content-type": "application/octet-stream"}}, 400, "body"),
        ("multipart_without_file", {"files": {"cloud": ("c.ply", b"ply", "application/x-ply")}}, 400, "file"),
        (
            "multipart_malformed",
            {"content": b"--x\r\nnot a part", "headers": {"content-type": "multipart/form-data"}},
            400,
            "body",
        ),
    ],
)
def test_rest_request_errors_name_the_field(
    name, request_kwargs, status, field, server, rest_client, scene_points
) -> None:
    if name == "npy_wrong_shape":
        request_kwargs = dict(request_kwargs, content=_npy(np.zeros((10, 4))))
    response = httpx.post(f"{server.http_url}/v1/plan", timeout=30, **request_kwargs)
    assert response.status_code == status, response.text
    body = response.json()
    assert body["field"] == field, body
    assert "Traceback" not in body["detail"]
    assert rest_client.plan(scene_points)["objects"]


# Metrics -----------------------------------------------------------------------------
def test_metrics_after_requests(server, rest_client, grpc_client, scene_points) -> None:
    rest_client.plan(scene_points)
    grpc_client.plan(scene_points)
    with pytest.raises(PlanError):
        grpc_client.plan(scene_points, {"voxel_size": -1.0})
    response = httpx.get(f"{server.http_url}/metrics")
    assert response.status_code == 200
    assert response.headers["content-type"].startswith("text/plain")
    text = response.text
    assert 'graspd_requests_total{status="OK",transport="rest"}' in text
    assert 'graspd_requests_total{status="OK",transport="grpc"}' in text
    assert 'graspd_requests_total{status="INVALID_ARGUMENT",transport="grpc"}' in text
    assert 'graspd_errors_total{error="InvalidArgument",transport="grpc"}' in text
    for stage in ("filter", "plane", "segment", "sample", "score", "total"):
        assert f'graspd_stage_latency_seconds_bucket{{le="0.001",stage="{stage}"}}' in text
    assert 'graspd_request_latency_seconds_count{transport="rest"}' in text
    assert "graspd_ready 1.0" in text
    assert "python_gc_objects_collected_total" not in text  # own registry, not the global default
