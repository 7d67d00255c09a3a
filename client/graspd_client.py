"""Small gRPC and REST clients for graspd; both return the same plain dict.

``plan(points, options=None, timeout=...)`` takes (N, 3) xyz in metres and an
options dict in the wire layout (the ``options`` object of the REST JSON, = the
``graspd.v1.PlanOptions`` fields, e.g. ``{"voxel_size": 0.004, "gripper":
{"preset": "baxter_electric"}, "workspace": {"lower": [-1, -1, -0.1], "upper":
[1, 1, 1]}}``; vectors as [x, y, z] or {"x", "y", "z"}), and returns the
``PlanResponse`` as a dict with proto field names. Failures raise ``PlanError``
with the gRPC-style ``code`` and the server's ``field: message`` detail.
"""

from __future__ import annotations

import base64
from typing import Any

import numpy as np

DEFAULT_TIMEOUT_S = 30.0


class PlanError(Exception):
    def __init__(self, code: str, message: str, *, field: str = "", http_status: int | None = None) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.http_status = http_status


def _vec(value: Any) -> Any:
    if isinstance(value, (list, tuple, np.ndarray)) and len(value) == 3:
        x, y, z = (float(v) for v in value)
        return {"x": x, "y": y, "z": z}
    return value


def normalize_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """Vectors given as [x, y, z] -> {"x", "y", "z"} (the wire form); copies."""
    options = dict(options or {})
    if isinstance(options.get("workspace"), dict):
        workspace = dict(options["workspace"])
        for key in ("lower", "upper"):
            if key in workspace:
                workspace[key] = _vec(workspace[key])
        options["workspace"] = workspace
    return options


def _pose(camera_pose: dict[str, Any] | None) -> dict[str, Any] | None:
    if camera_pose is None:
        return None
    pose = dict(camera_pose)
    if "position" in pose:
        pose["position"] = _vec(pose["position"])
    if isinstance(pose.get("orientation"), (list, tuple, np.ndarray)):
        x, y, z, w = (float(v) for v in pose["orientation"])
        pose["orientation"] = {"x": x, "y": y, "z": z, "w": w}
    return pose


def points_bytes(points: np.ndarray) -> bytes:
    return np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3)).tobytes()


class GrpcClient:
    """``graspd.v1.GraspPlanner`` over one insecure channel (use as a context manager)."""

    def __init__(self, target: str = "127.0.0.1:50051", *, timeout: float = DEFAULT_TIMEOUT_S, max_message_bytes: int = 256 * 1024 * 1024) -> None:
        import grpc

        from service.proto import graspd_pb2_grpc

        self.timeout = timeout
        self.channel = grpc.insecure_channel(
            target,
            options=[("grpc.max_send_message_length", max_message_bytes), ("grpc.max_receive_message_length", max_message_bytes)],
        )
        self.stub = graspd_pb2_grpc.GraspPlannerStub(self.channel)

    def request(self, points: np.ndarray, options: dict | None = None, *, frame: str | None = None, camera_pose: dict | None = None, rgb: np.ndarray | None = None):
        from google.protobuf import json_format

        from service.proto import graspd_pb2

        cloud = graspd_pb2.PointCloud(points=points_bytes(points))
        if rgb is not None:
            cloud.rgb = np.asarray(rgb, dtype=np.uint8).tobytes()
        if frame is not None:
            cloud.frame = frame
        if camera_pose is not None:
            json_format.ParseDict(_pose(camera_pose), cloud.camera_pose)
        request = graspd_pb2.PlanRequest(cloud=cloud)
        json_format.ParseDict(normalize_options(options), request.options)
        return request

    def plan(self, points: np.ndarray, options: dict | None = None, *, timeout: float | None = None, **cloud: Any) -> dict[str, Any]:
        import grpc
        from google.protobuf import json_format

        try:
            response = self.stub.Plan(self.request(points, options, **cloud), timeout=timeout or self.timeout)
        except grpc.RpcError as exc:
            detail = exc.details() or ""
            raise PlanError(exc.code().name, detail, field=detail.split(":", 1)[0] if ":" in detail else "") from None
        return json_format.MessageToDict(response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True)

    def health(self, service: str = "", *, timeout: float = 5.0) -> str:
        """SERVING / NOT_SERVING / SERVICE_UNKNOWN from ``grpc.health.v1``."""
        from grpc_health.v1 import health_pb2, health_pb2_grpc

        response = health_pb2_grpc.HealthStub(self.channel).Check(health_pb2.HealthCheckRequest(service=service), timeout=timeout)
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> GrpcClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()


class RestClient:
    """``POST /v1/plan`` with base64 float32 points (use as a context manager)."""

    def __init__(self, base_url: str = "http://127.0.0.1:8000", *, timeout: float = DEFAULT_TIMEOUT_S) -> None:
        import httpx

        self.http = httpx.Client(base_url=base_url, timeout=timeout)
        self.timeout = timeout

    def plan(self, points: np.ndarray, options: dict | None = None, *, timeout: float | None = None, frame: str | None = None, camera_pose: dict | None = None, rgb: np.ndarray | None = None) -> dict[str, Any]:
        cloud: dict[str, Any] = {"points": base64.b64encode(points_bytes(points)).decode("ascii")}
        if rgb is not None:
            cloud["rgb"] = base64.b64encode(np.asarray(rgb, dtype=np.uint8).tobytes()).decode("ascii")
        if frame is not None:
            cloud["frame"] = frame
        if camera_pose is not None:
            cloud["camera_pose"] = _pose(camera_pose)
        body: dict[str, Any] = {"cloud": cloud}
        if options:
            body["options"] = normalize_options(options)
        return self._check(self.http.post("/v1/plan", json=body, timeout=timeout or self.timeout))

    def plan_file(self, data: bytes, content_type: str, options: dict | None = None, *, timeout: float | None = None, multipart: bool = False, filename: str = "cloud") -> dict[str, Any]:
        """Upload a .npy / PLY / PCD file, raw or as multipart field ``file``; options in the query."""
        import json

        params = {"options": json.dumps(normalize_options(options))} if options else None
        if multipart:
            response = self.http.post("/v1/plan", params=params, files={"file": (filename, data, content_type)}, timeout=timeout or self.timeout)
        else:
            response = self.http.post("/v1/plan", params=params, content=data, headers={"content-type": content_type}, timeout=timeout or self.timeout)
        return self._check(response)

    def ready(self) -> bool:
        return self.http.get("/readyz").status_code == 200

    @staticmethod
    def _check(response) -> dict[str, Any]:
        if response.status_code == 200:
            return response.json()
        try:
            body = response.json()
        except ValueError:
            body = {"code": "UNKNOWN", "message": response.text[:500], "field": ""}
        raise PlanError(body.get("code", "UNKNOWN"), body.get("detail") or body.get("message", ""), field=body.get("field", ""), http_status=response.status_code)

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> RestClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()
