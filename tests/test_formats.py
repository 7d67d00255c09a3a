"""Grasps in graspnetAPI's and MoveIt's formats, for real plans from the real server on loopback.

The graspnet checks read the array with graspnetAPI's documented row layout, written
out below on purpose rather than imported from the code under test, and rebuild
graspd's poses from it: the rotation's columns are the approach and closing axes, and
the fingertip centre is ``depth`` in front of ``translation`` along the approach.
"""

from __future__ import annotations

import io
from typing import Any

import httpx
import numpy as np
import pytest
from loopback import Server, table_scene
from scipy.spatial.transform import Rotation

from client.formats import plan_gripper, to_graspnet_array, to_moveit_grasps
from client.graspd_client import GrpcClient, npy_bytes
from service.core.gripper import BAXTER_ELECTRIC
from service.core.transform import Transform
from service.serving.formats import GraspPoses, from_graspnet

# graspnetAPI's row (graspnetAPI/grasp.py): [score, width, height, depth, rotation (9), translation (3), object_id]
SCORE, WIDTH, HEIGHT, DEPTH, OBJECT_ID = 0, 1, 2, 3, 16
ROTATION, TRANSLATION = slice(4, 13), slice(13, 16)
# moveit_msgs/Grasp's fields (moveit_msgs/msg/Grasp.msg).
MOVEIT_GRASP_FIELDS = {
    "id",
    "pre_grasp_posture",
    "grasp_posture",
    "grasp_pose",
    "grasp_quality",
    "pre_grasp_approach",
    "post_grasp_retreat",
    "post_place_retreat",
    "max_contact_force",
    "allowed_touch_objects",
}
TIMEOUT_S = 60.0


def _post_npy(server: Server, params: dict[str, str] | None = None) -> httpx.Response:
    return httpx.post(
        f"{server.http_url}/v1/plan",
        content=npy_bytes(table_scene()),
        headers={"content-type": "application/octet-stream"},
        params=params,
        timeout=TIMEOUT_S,
    )


def _vec(value: dict[str, float]) -> np.ndarray:
    return np.array([value.get(k, 0.0) for k in "xyz"])


@pytest.fixture(scope="module")
def json_plan(server: Server) -> dict[str, Any]:
    response = _post_npy(server)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["grasps"], "the table scene should give grasps"
    return plan


@pytest.fixture(scope="module")
def graspnet_response(server: Server) -> httpx.Response:
    return _post_npy(server, {"format": "graspnet"})


@pytest.fixture(scope="module")
def graspnet_array(graspnet_response: httpx.Response) -> np.ndarray:
    assert graspnet_response.status_code == 200, graspnet_response.text
    return np.load(io.BytesIO(graspnet_response.content), allow_pickle=False)


def test_rest_graspnet_is_an_npy_of_the_documented_layout(
    graspnet_response: httpx.Response, graspnet_array: np.ndarray, json_plan: dict[str, Any]
) -> None:
    assert graspnet_response.headers["content-type"] == "application/octet-stream"
    assert graspnet_array.dtype == np.float64
    assert graspnet_array.shape == (len(json_plan["grasps"]), 17)
    for row, grasp in zip(graspnet_array, json_plan["grasps"], strict=True):
        R = row[ROTATION].reshape(3, 3)
        np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-9)
        assert np.linalg.det(R) == pytest.approx(1.0)
        np.testing.assert_array_equal(R, np.reshape(grasp["rotation"], (3, 3)))
        np.testing.assert_allclose(R[:, 0], _vec(grasp["approach"]), atol=1e-12)  # x = approach
        np.testing.assert_allclose(R[:, 1], _vec(grasp["closing"]), atol=1e-12)  # y = width direction
        # The fingertips reach `depth` in front of graspnet's translation along the approach.
        fingertip_centre = row[TRANSLATION] + row[DEPTH] * R[:, 0]
        np.testing.assert_allclose(fingertip_centre, _vec(grasp["position"]), atol=1e-12)
        # ... and the translation is where the jaws close: both contacts on its closing line, inside the opening.
        contacts = (np.array([_vec(c) for c in grasp["contacts"]]) - row[TRANSLATION]) @ R
        np.testing.assert_allclose(contacts[:, [0, 2]], 0.0, atol=1e-6)
        assert np.all(np.abs(contacts[:, 1]) <= row[WIDTH] / 2 + 1e-9)
        assert row[SCORE] == grasp["score"]
        assert row[WIDTH] == grasp["width"]
        assert row[DEPTH] == grasp["depth"]
        assert row[HEIGHT] == BAXTER_ELECTRIC.finger_breadth
        assert row[OBJECT_ID] == grasp["object_id"]


def test_rest_graspnet_equals_the_client_helper(
    graspnet_array: np.ndarray, json_plan: dict[str, Any], grpc_client: GrpcClient
) -> None:
    np.testing.assert_array_equal(to_graspnet_array(json_plan), graspnet_array)
    # The same cloud over gRPC plans the same grasps (the scene is noise-free), so the helper agrees there too.
    np.testing.assert_array_equal(to_graspnet_array(grpc_client.plan(table_scene())), graspnet_array)


def test_graspnet_array_converts_back_to_the_plan(graspnet_array: np.ndarray, json_plan: dict[str, Any]) -> None:
    grasps, heights = from_graspnet(graspnet_array)
    expected = GraspPoses.from_response(json_plan)
    np.testing.assert_allclose(grasps.position, expected.position, atol=1e-12)
    np.testing.assert_array_equal(grasps.rotation, expected.rotation)
    np.testing.assert_array_equal(grasps.object_id, expected.object_id)
    np.testing.assert_array_equal(heights, BAXTER_ELECTRIC.finger_breadth)


def test_default_and_json_format_are_the_plain_response(server: Server, json_plan: dict[str, Any]) -> None:
    response = _post_npy(server, {"format": "json"})
    assert response.status_code == 200
    assert response.headers["content-type"] == "application/json"
    explicit = response.json()
    for plan in (explicit, json_plan):
        plan.pop("timings_ms")  # the only field that differs between two plans of one cloud
    assert explicit == json_plan


def test_unknown_format_is_400_naming_format_and_the_server_keeps_serving(server: Server) -> None:
    response = _post_npy(server, {"format": "ply"})
    assert response.status_code == 400
    body = response.json()
    assert body["code"] == "INVALID_ARGUMENT"
    assert body["field"] == "format"
    assert "'ply'" in body["message"] and "json" in body["message"] and "graspnet" in body["message"]
    assert _post_npy(server, {"format": "graspnet"}).status_code == 200
    assert httpx.get(f"{server.http_url}/readyz", timeout=5).status_code == 200


def _pose_matrix(pose: dict[str, Any]) -> np.ndarray:
    q = pose["orientation"]
    return Transform.from_quat_xyzw([q["x"], q["y"], q["z"], q["w"]], _vec(pose["position"])).as_matrix()


def _grasp_matrix(grasp: dict[str, Any]) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = np.reshape(grasp["rotation"], (3, 3))
    matrix[:3, 3] = _vec(grasp["position"])
    return matrix


def test_moveit_grasps_are_the_plan_poses(json_plan: dict[str, Any]) -> None:
    moveit = to_moveit_grasps(json_plan)
    assert len(moveit) == len(json_plan["grasps"])
    up = np.array([json_plan["support_plane"][k] for k in "abc"])
    up /= np.linalg.norm(up)
    for rank, (message, grasp) in enumerate(zip(moveit, json_plan["grasps"], strict=True)):
        assert set(message) == MOVEIT_GRASP_FIELDS
        assert message["id"] == f"grasp_{rank}_object_{grasp['object_id']}"
        assert message["grasp_pose"]["header"]["frame_id"] == json_plan["frame"]
        np.testing.assert_allclose(_pose_matrix(message["grasp_pose"]["pose"]), _grasp_matrix(grasp), atol=1e-9)
        approach = message["pre_grasp_approach"]
        assert approach["direction"]["header"]["frame_id"] == json_plan["frame"]
        np.testing.assert_allclose(_vec(approach["direction"]["vector"]), _vec(grasp["approach"]), atol=1e-12)
        assert approach["desired_distance"] == pytest.approx(0.10)
        assert 0 < approach["min_distance"] <= approach["desired_distance"]
        np.testing.assert_allclose(_vec(message["post_grasp_retreat"]["direction"]["vector"]), up, atol=1e-12)
        opened = message["pre_grasp_posture"]["points"][0]["positions"]
        closed = message["grasp_posture"]["points"][0]["positions"]
        assert sum(opened) == pytest.approx(grasp["width"])
        assert sum(closed) == pytest.approx(BAXTER_ELECTRIC.min_width)
        calibrated = "grasp_success" in json_plan["versions"] or "success_model" in json_plan["versions"]
        assert message["grasp_quality"] == pytest.approx(grasp["p_success"] if calibrated else grasp["score"])


def test_moveit_grasp_pose_takes_the_end_effector_offset(json_plan: dict[str, Any]) -> None:
    # A wrist 12 cm behind the fingertips whose z axis is the approach (a common hand convention).
    T_grasp_eef = Transform(Rotation.from_euler("y", 90, degrees=True), [-0.12, 0.0, 0.0])
    moveit = to_moveit_grasps(json_plan, frame_id="world", T_grasp_eef=T_grasp_eef.as_matrix(), approach_distance=0.2)
    for message, grasp in zip(moveit, json_plan["grasps"], strict=True):
        T_frame_eef = _grasp_matrix(grasp) @ T_grasp_eef.as_matrix()
        assert message["grasp_pose"]["header"]["frame_id"] == "world"
        np.testing.assert_allclose(_pose_matrix(message["grasp_pose"]["pose"]), T_frame_eef, atol=1e-9)
        # The wrist's z is the approach, and it sits 12 cm back along it.
        np.testing.assert_allclose(T_frame_eef[:3, 2], _vec(grasp["approach"]), atol=1e-9)
        assert message["pre_grasp_approach"]["desired_distance"] == pytest.approx(0.2)
        np.testing.assert_allclose(
            _vec(message["pre_grasp_approach"]["direction"]["vector"]), _vec(grasp["approach"]), atol=1e-12
        )


def test_plan_gripper_follows_the_request_options() -> None:
    assert plan_gripper({}) == BAXTER_ELECTRIC
    custom = plan_gripper({}, {"gripper": {"geometry": {"finger_breadth": 0.03}}})
    assert custom.finger_breadth == 0.03 and custom.name == "baxter_electric+custom"
    with pytest.raises(ValueError, match=r"options\.gripper\.geometry\.finger_span"):
        plan_gripper({}, {"gripper": {"geometry": {"finger_span": 0.03}}})
    with pytest.raises(ValueError, match=r"options\.gripper\.preset"):
        plan_gripper({}, {"gripper": {"preset": "robotiq"}})
