"""Small gRPC and REST clients for graspd; both return the same plain dict.

``plan(points, options=None, timeout=...)`` takes (N, 3) xyz in metres and an
options dict in the wire layout (the ``options`` object of the REST JSON, = the
``graspd.v1.PlanOptions`` fields, e.g. ``{"voxel_size": 0.004, "gripper":
{"preset": "baxter_electric"}, "workspace": {"lower": [-1, -1, -0.1], "upper":
[1, 1, 1]}}``; vectors as [x, y, z] or {"x", "y", "z"}), and returns the
``PlanResponse`` as a dict with proto field names. Failures raise ``PlanError``
with the gRPC-style ``code`` and the server's ``field: message`` detail.

Both take ``api_key`` (sent as ``x-api-key``) and TLS files: ``tls_ca`` (the
CA that signed the server certificate), ``tls_cert`` + ``tls_key`` (a client
certificate, for mutual TLS). Either file turns TLS on; without ``tls_ca`` the
system's trust store checks the server (``GrpcClient(..., tls=True)`` asks for
that with no file at all; ``RestClient`` takes it from an ``https://`` URL).
``last_request_id`` is the server's ``x-request-id`` of the last call; pass
``request_id=`` to ``plan`` to choose it.
"""

from __future__ import annotations

import base64
import io
import json
import ssl
from typing import Any

import grpc
import httpx
import numpy as np
from google.protobuf import json_format
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.core.transform import Transform
from service.proto import graspd_pb2, graspd_pb2_grpc

DEFAULT_TIMEOUT_S = 30.0


class PlanError(Exception):
    def __init__(
        self, code: str, message: str, *, field: str = "", http_status: int | None = None, request_id: str | None = None
    ) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.http_status = http_status
        self.request_id = request_id


def _read(path: str | None) -> bytes | None:
    if path is None:
        return None
    with open(path, "rb") as file:
        return file.read()


def ssl_context(tls_ca: str | None, tls_cert: str | None = None, tls_key: str | None = None) -> ssl.SSLContext | None:
    """An ``ssl.SSLContext`` trusting ``tls_ca`` (the system's store without it) and presenting
    ``tls_cert`` when given; None when neither is given (the caller's default verification)."""
    if tls_ca is None and tls_cert is None:
        return None
    context = ssl.create_default_context(cafile=tls_ca)
    if tls_cert is not None:
        context.load_cert_chain(tls_cert, tls_key)
    return context


def grpc_channel(
    target: str,
    *,
    tls: bool = False,
    tls_ca: str | None = None,
    tls_cert: str | None = None,
    tls_key: str | None = None,
    options: list[tuple[str, Any]] | None = None,
) -> grpc.Channel:
    """An insecure channel, or a TLS one when ``tls`` or a TLS file is given: the server checked
    against ``tls_ca`` (root certificates of the system without it), mutual with ``tls_cert``/``tls_key``."""
    options = list(options or [])
    if not (tls or tls_ca is not None or tls_cert is not None):
        return grpc.insecure_channel(target, options=options)
    credentials = grpc.ssl_channel_credentials(
        root_certificates=_read(tls_ca), private_key=_read(tls_key), certificate_chain=_read(tls_cert)
    )
    return grpc.secure_channel(target, credentials, options=options)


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


def _wire_pose(camera_pose: dict[str, Any]) -> dict[str, Any]:
    """Position [x, y, z] and orientation [x, y, z, w] -> the wire's {"x", ...} objects; copies."""
    pose = dict(camera_pose)
    if "position" in pose:
        pose["position"] = _vec(pose["position"])
    if isinstance(pose.get("orientation"), (list, tuple, np.ndarray)):
        x, y, z, w = (float(v) for v in pose["orientation"])
        pose["orientation"] = {"x": x, "y": y, "z": z, "w": w}
    return pose


def points_bytes(points: np.ndarray) -> bytes:
    return np.ascontiguousarray(np.asarray(points, dtype="<f4").reshape(-1, 3)).tobytes()


def npy_bytes(points: np.ndarray) -> bytes:
    """(N, 3) points as the bytes of a little-endian float32 ``.npy`` file."""
    buffer = io.BytesIO()
    np.save(buffer, np.asarray(points, dtype="<f4"))
    return buffer.getvalue()


def pose_from_transform(T: Transform | np.ndarray) -> dict[str, Any]:
    """A ``service.core.transform.Transform`` or a 4x4 matrix -> the wire ``Pose``."""
    if not isinstance(T, Transform):
        T = Transform.from_matrix(np.asarray(T))
    return _wire_pose({"position": T.translation.tolist(), "orientation": T.quat_xyzw().tolist()})


def _metadata_value(metadata: Any, key: str) -> str | None:
    """``key``'s value in gRPC metadata: (key, value) pairs at run time, whatever the stubs declare."""
    return dict(metadata or ()).get(key)


class GrpcClient:
    """``graspd.v1.GraspPlanner`` over one channel, insecure or TLS (use as a context manager)."""

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        max_message_bytes: int = 256 * 1024 * 1024,
        api_key: str | None = None,
        tls: bool = False,
        tls_ca: str | None = None,
        tls_cert: str | None = None,
        tls_key: str | None = None,
    ) -> None:
        self.timeout = timeout
        self.api_key = api_key
        self.last_request_id: str | None = None
        self.channel = grpc_channel(
            target,
            tls=tls,
            tls_ca=tls_ca,
            tls_cert=tls_cert,
            tls_key=tls_key,
            options=[
                ("grpc.max_send_message_length", max_message_bytes),
                ("grpc.max_receive_message_length", max_message_bytes),
            ],
        )
        self.stub = graspd_pb2_grpc.GraspPlannerStub(self.channel)

    def metadata(self, request_id: str | None = None) -> list[tuple[str, str]]:
        metadata: list[tuple[str, str]] = []
        if self.api_key:
            metadata.append(("x-api-key", self.api_key))
        if request_id:
            metadata.append(("x-request-id", request_id))
        return metadata

    def request(
        self,
        points: np.ndarray,
        options: dict[str, Any] | None = None,
        *,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
        rgb: np.ndarray | None = None,
    ) -> graspd_pb2.PlanRequest:
        cloud = graspd_pb2.PointCloud(points=points_bytes(points))
        if rgb is not None:
            cloud.rgb = np.asarray(rgb, dtype=np.uint8).tobytes()
        if frame is not None:
            cloud.frame = frame
        if camera_pose is not None:
            json_format.ParseDict(_wire_pose(camera_pose), cloud.camera_pose)
        request = graspd_pb2.PlanRequest(cloud=cloud)
        json_format.ParseDict(normalize_options(options), request.options)
        return request

    def plan(
        self,
        points: np.ndarray,
        options: dict[str, Any] | None = None,
        *,
        timeout: float | None = None,
        request_id: str | None = None,
        **cloud: Any,
    ) -> dict[str, Any]:
        try:
            response, call = self.stub.Plan.with_call(
                self.request(points, options, **cloud),
                timeout=timeout or self.timeout,
                metadata=self.metadata(request_id),
            )
            self.last_request_id = _metadata_value(call.initial_metadata(), "x-request-id")
        except grpc.RpcError as exc:
            detail = exc.details() or ""
            trailing = exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None
            self.last_request_id = _metadata_value(trailing, "x-request-id")
            raise PlanError(
                exc.code().name,
                detail,
                field=detail.split(":", 1)[0] if ":" in detail else "",
                request_id=self.last_request_id,
            ) from None
        return json_format.MessageToDict(
            response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )

    def health(self, service: str = "", *, timeout: float = 5.0) -> str:
        """SERVING / NOT_SERVING / SERVICE_UNKNOWN from ``grpc.health.v1``."""
        response = health_pb2_grpc.HealthStub(self.channel).Check(
            health_pb2.HealthCheckRequest(service=service), timeout=timeout
        )
        return health_pb2.HealthCheckResponse.ServingStatus.Name(response.status)

    def close(self) -> None:
        self.channel.close()

    def __enter__(self) -> GrpcClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()


class RestClient:
    """``POST /v1/plan`` with base64 float32 points (use as a context manager)."""

    def __init__(
        self,
        base_url: str = "http://127.0.0.1:8000",
        *,
        timeout: float = DEFAULT_TIMEOUT_S,
        api_key: str | None = None,
        tls_ca: str | None = None,
        tls_cert: str | None = None,
        tls_key: str | None = None,
    ) -> None:
        headers = {"x-api-key": api_key} if api_key else {}
        context = ssl_context(tls_ca, tls_cert, tls_key)
        # Without TLS files httpx's own default: certifi's CAs for an https:// URL.
        verify: ssl.SSLContext | bool = context if context is not None else True
        self.http = httpx.Client(base_url=base_url, timeout=timeout, headers=headers, verify=verify)
        self.timeout = timeout
        self.last_request_id: str | None = None

    def plan(
        self,
        points: np.ndarray,
        options: dict[str, Any] | None = None,
        *,
        timeout: float | None = None,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
        rgb: np.ndarray | None = None,
        request_id: str | None = None,
    ) -> dict[str, Any]:
        cloud: dict[str, Any] = {"points": base64.b64encode(points_bytes(points)).decode("ascii")}
        if rgb is not None:
            cloud["rgb"] = base64.b64encode(np.asarray(rgb, dtype=np.uint8).tobytes()).decode("ascii")
        if frame is not None:
            cloud["frame"] = frame
        if camera_pose is not None:
            cloud["camera_pose"] = _wire_pose(camera_pose)
        body: dict[str, Any] = {"cloud": cloud}
        if options:
            body["options"] = normalize_options(options)
        headers = {"x-request-id": request_id} if request_id else None
        return self._check(self.http.post("/v1/plan", json=body, timeout=timeout or self.timeout, headers=headers))

    def plan_file(
        self,
        data: bytes,
        content_type: str,
        options: dict[str, Any] | None = None,
        *,
        timeout: float | None = None,
        multipart: bool = False,
        filename: str = "cloud",
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
    ) -> dict[str, Any]:
        """Upload a .npy / PLY / PCD file, raw or as multipart field ``file``; options, frame and camera
        pose in the query."""
        params: dict[str, str] = {}
        if options:
            params["options"] = json.dumps(normalize_options(options))
        if frame is not None:
            params["frame"] = frame
        if camera_pose is not None:
            params["camera_pose"] = json.dumps(_wire_pose(camera_pose))
        if multipart:
            response = self.http.post(
                "/v1/plan",
                params=params or None,
                files={"file": (filename, data, content_type)},
                timeout=timeout or self.timeout,
            )
        else:
            response = self.http.post(
                "/v1/plan",
                params=params or None,
                content=data,
                headers={"content-type": content_type},
                timeout=timeout or self.timeout,
            )
        return self._check(response)

    def ready(self) -> bool:
        return self.http.get("/readyz").status_code == 200

    def _check(self, response: httpx.Response) -> dict[str, Any]:
        self.last_request_id = response.headers.get("x-request-id")
        if response.status_code == 200:
            return response.json()
        try:
            body = response.json()
        except ValueError:
            body = {"code": "UNKNOWN", "message": response.text[:500], "field": ""}
        raise PlanError(
            body.get("code", "UNKNOWN"),
            body.get("detail") or body.get("message", ""),
            field=body.get("field", ""),
            http_status=response.status_code,
            request_id=self.last_request_id,
        )

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> RestClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()
