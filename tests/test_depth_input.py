"""Depth images in (``cloud.depth``, ``service.core.depth_io``), and pixel and mask targets.

- deprojection matches the synthetic renderer's cloud point for point (its rays go
  through pixel centres at i + 0.5, so it is sent cx - 0.5, cy - 0.5 in the OpenCV
  convention the wire uses), skips 0 and NaN, and a uint16 image with its depth scale
  gives the same points to within its millimetre;
- end to end, against the session's real ``graspd serve`` on loopback: a depth image
  (uint16 and float32) plans exactly as the same scene sent as a cloud, over REST and
  gRPC; a pixel and a mask of one object select it; bad sizes, encodings and
  intrinsics are INVALID_ARGUMENT naming the field; the server plans on after;
- REST: a 16-bit PNG (and an (H, W) .npy) uploaded with the intrinsics as a query
  parameter plans as the JSON depth image, with a target in the query too; a PNG
  without intrinsics or not 16-bit is a 400 naming the field.
"""

from __future__ import annotations

import io
import json
from typing import Any

import httpx
import numpy as np
import pytest
from PIL import Image

from client.graspd_client import DepthInput, PlanError, pose_from_transform
from service.core.depth_io import DepthImage, Intrinsics, deproject, depth_from_bytes
from service.core.transform import Transform
from service.scenes import synthetic

# Small enough for the suite's server limit of 20,000 points.
RENDER = synthetic.Intrinsics(width=160, height=120, fx=154.0, fy=154.0, cx=80.0, cy=60.0)
WIRE = Intrinsics(fx=154.0, fy=154.0, cx=79.5, cy=59.5, width=160, height=120)  # the same camera, OpenCV convention


@pytest.fixture(scope="module")
def view() -> synthetic.RenderedCloud:
    return synthetic.render_point_cloud(synthetic.standard_scene(seed=0), intrinsics=RENDER)


def _depth_input(view: synthetic.RenderedCloud, image: np.ndarray, scale: float | None = None) -> DepthInput:
    return DepthInput(image, fx=WIRE.fx, fy=WIRE.fy, cx=WIRE.cx, cy=WIRE.cy, depth_scale=scale)


def _pose(view: synthetic.RenderedCloud) -> dict[str, Any]:
    return pose_from_transform(Transform.from_matrix(view.T_world_camera))


def test_deprojection_matches_the_renderer_and_skips_invalid_depth(view) -> None:
    found = deproject(DepthImage(view.depth, WIRE))
    np.testing.assert_allclose(found.points, view.points_camera, atol=2e-6)
    np.testing.assert_array_equal(found.pixels, view.pixels[:, 0] * WIRE.width + view.pixels[:, 1])
    holes = view.depth.copy()
    holes[50:60, 70:90] = np.nan  # NaN and 0 are no depth
    holes[0:5, :] = 0.0
    skipped = int((view.depth[50:60, 70:90] > 0).sum() + (view.depth[0:5, :] > 0).sum())
    assert len(deproject(DepthImage(holes, WIRE)).points) == len(found.points) - skipped


def test_a_uint16_image_with_its_depth_scale_is_the_same_to_its_millimetre(view) -> None:
    millimetres = np.round(view.depth * 1000).astype("<u2")
    decoded = depth_from_bytes(millimetres.tobytes(), "UINT16", 0.001, WIRE)
    assert np.abs(decoded - view.depth).max() <= 0.0005 + 1e-6
    assert ((decoded > 0) == (view.depth > 0)).all()


def test_a_depth_image_plans_as_the_same_scene_sent_as_a_cloud(view, rest_client, grpc_client) -> None:
    pose = _pose(view)
    millimetres = np.round(view.depth * 1000).astype(np.uint16)
    cloud = Transform.from_matrix(view.T_world_camera).apply(
        deproject(DepthImage(depth_from_bytes(millimetres.tobytes(), "UINT16", 0.001, WIRE), WIRE)).points.astype(float)
    )
    as_cloud = rest_client.plan(cloud.astype("<f4"), camera_pose=pose, frame="base")
    assert as_cloud["grasps"] and as_cloud["warnings"] == []
    for client in (rest_client, grpc_client):
        for image, scale in ((millimetres, 0.001), (millimetres, None)):  # 0.001 is the default scale
            as_depth = client.plan(None, depth=_depth_input(view, image, scale), camera_pose=pose, frame="base")
            assert as_depth["grasps"] == as_cloud["grasps"] and as_depth["objects"] == as_cloud["objects"]
    # float32 metres, and no pose: the plan comes back in the camera frame
    camera = grpc_client.plan(None, depth=_depth_input(view, view.depth))
    assert camera["frame"] == "camera" and camera["grasps"]


def _largest_object(view: synthetic.RenderedCloud) -> tuple[int, np.ndarray]:
    labels, counts = np.unique(view.labels[view.labels >= 0], return_counts=True)
    label = int(labels[np.argmax(counts)])
    mask = np.zeros(view.depth.shape, bool)
    rows, cols = view.pixels[view.labels == label].T
    mask[rows, cols] = True
    return label, mask


def test_a_pixel_or_a_mask_selects_the_object_under_it(view, rest_client, grpc_client) -> None:
    label, mask = _largest_object(view)
    rows, cols = np.nonzero(mask)
    middle = int(np.argmin((rows - rows.mean()) ** 2 + (cols - cols.mean()) ** 2))  # a pixel well inside it
    pixel = [int(cols[middle]), int(rows[middle])]
    truth = view.points_world[view.labels == label].mean(axis=0)
    chosen = set()
    for client in (rest_client, grpc_client):
        for target in ({"pixel": pixel}, {"mask": mask}):
            response = client.plan(None, depth=_depth_input(view, view.depth), camera_pose=_pose(view), target=target)
            target_id = response["target_object_id"]
            assert {g["object_id"] for g in response["grasps"]} <= {target_id}
            obj = next(o for o in response["objects"] if o["id"] == target_id)
            assert np.linalg.norm([obj["centroid"][k] - truth[i] for i, k in enumerate("xyz")]) < 0.03
            chosen.add(target_id)
    assert len(chosen) == 1  # the same object every way


BAD = [
    (lambda d: {**d, "data": d["data"][:-8]}, "cloud.depth.data", "bytes, expected width x height x 2"),
    (lambda d: {**d, "intrinsics": {**d["intrinsics"], "fx": 0}}, "cloud.depth.intrinsics.fx", "focal length > 0"),
    (lambda d: {**d, "intrinsics": {**d["intrinsics"], "width": 0}}, "cloud.depth.intrinsics.width", "[1, 8192]"),
    (lambda d: {**d, "depth_scale": 2.0}, "cloud.depth.depth_scale", "in (0, 1]"),
    (lambda d: {k: v for k, v in d.items() if k != "encoding"}, "cloud.depth.encoding", ""),
]


@pytest.mark.parametrize("spoil, field, message", BAD, ids=[case[1] for case in BAD])
def test_a_bad_depth_image_is_refused_naming_the_field(view, rest_client, grpc_client, spoil, field, message) -> None:
    fields = spoil(_depth_input(view, np.round(view.depth * 1000).astype(np.uint16)).fields())
    for client in (rest_client, grpc_client):
        with pytest.raises(PlanError) as error:
            client.plan(None, depth=_Spoilt(fields))
        assert error.value.code == "INVALID_ARGUMENT" and field in str(error.value), error.value
        assert message in str(error.value), error.value


class _Spoilt(DepthInput):
    """A depth message given field by field: what a correct ``DepthInput`` never sends."""

    spoilt: dict[str, Any]

    def __init__(self, fields: dict[str, Any]) -> None:
        super().__init__(np.zeros((1, 1), np.float32), 1.0, 1.0, 0.0, 0.0)
        object.__setattr__(self, "spoilt", fields)

    def fields(self) -> dict[str, Any]:
        return dict(self.spoilt)


def test_pixel_targets_need_a_depth_image_and_points_and_depth_do_not_mix(view, rest_client, grpc_client) -> None:
    depth = _depth_input(view, view.depth)
    for client in (rest_client, grpc_client):
        with pytest.raises(PlanError) as error:
            client.plan(view.points_world, target={"pixel": [10, 10]})
        assert "target.pixel: needs a depth image" in str(error.value), error.value
        with pytest.raises(PlanError) as error:
            client.plan(view.points_world[:100], depth=depth)
        assert "cloud: give points or depth, not both" in str(error.value), error.value
        with pytest.raises(PlanError) as error:
            client.plan(None, depth=depth, target={"pixel": [500, 10]})
        assert "target.pixel: (500, 10) is outside the 160 x 120 image" in str(error.value), error.value
        assert client.plan(None, depth=depth)["grasps"]  # serving on


def _png(values: np.ndarray) -> bytes:
    out = io.BytesIO()
    Image.fromarray(values).save(out, format="PNG")
    return out.getvalue()


def test_a_depth_png_upload_plans_as_the_json_depth_image(view, server, rest_client) -> None:
    millimetres = np.round(view.depth * 1000).astype(np.uint16)
    pose = _pose(view)
    as_json = rest_client.plan(None, depth=_depth_input(view, millimetres, 0.001), camera_pose=pose, frame="base")
    query = {
        "intrinsics": json.dumps({"fx": WIRE.fx, "fy": WIRE.fy, "cx": WIRE.cx, "cy": WIRE.cy}),
        "depth_scale": "0.001",
        "camera_pose": json.dumps(pose),
        "frame": "base",
    }
    npy = io.BytesIO()
    np.save(npy, millimetres)
    for body, content_type in ((_png(millimetres), "image/png"), (npy.getvalue(), "application/octet-stream")):
        reply = httpx.post(
            f"{server.http_url}/v1/plan", params=query, content=body, headers={"content-type": content_type}, timeout=60
        )
        assert reply.status_code == 200, reply.text
        assert reply.json()["grasps"] == as_json["grasps"]
    # a target in the query, as for any binary body
    label, mask = _largest_object(view)
    rows, cols = np.nonzero(mask)
    targeted = httpx.post(
        f"{server.http_url}/v1/plan",
        params={**query, "target": json.dumps({"pixel": {"u": int(cols[0]), "v": int(rows[0])}})},
        content=_png(millimetres),
        headers={"content-type": "image/png"},
        timeout=60,
    ).json()
    assert {g["object_id"] for g in targeted["grasps"]} <= {targeted["target_object_id"]}


def test_a_png_without_intrinsics_or_not_16_bit_is_refused(view, server) -> None:
    millimetres = np.round(view.depth * 1000).astype(np.uint16)
    intrinsics = json.dumps({"fx": WIRE.fx, "fy": WIRE.fy, "cx": WIRE.cx, "cy": WIRE.cy})
    cases = [
        ({}, _png(millimetres), "intrinsics", "give its intrinsics"),
        ({"intrinsics": intrinsics}, _png((millimetres // 256).astype(np.uint8)), "body", "must be 16-bit greyscale"),
        ({"intrinsics": intrinsics}, b"\x89PNG\r\n\x1a\nnot really", "body", "not a readable PNG"),
    ]
    for params, body, field, message in cases:
        reply = httpx.post(
            f"{server.http_url}/v1/plan", params=params, content=body, headers={"content-type": "image/png"}, timeout=60
        )
        assert reply.status_code == 400, reply.text
        assert reply.json()["field"] == field and message in reply.json()["message"], reply.json()
    assert httpx.get(f"{server.http_url}/readyz", timeout=10).status_code == 200
