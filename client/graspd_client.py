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

``retry=RetryPolicy()`` (off by default: a refusal is raised at once) retries a plan
that a replica refused because it was full (HTTP 429 / ``RESOURCE_EXHAUSTED``
that says when to come back) or that could not be served (``UNAVAILABLE``, HTTP
502 / 503, a connection refused or reset, a gRPC stream reset when a replica
died mid-plan behind a proxy): it waits the server's ``Retry-After``
plus a jittered exponential back-off, and never past the call's timeout, which
bounds the whole call, retries included. A plan has no side effects, so a retry
is always safe; a ``RESOURCE_EXHAUSTED`` for a request over a server limit
(points, body size) says no ``retry after`` and is raised at once.
"""

from __future__ import annotations

import base64
import io
import json
import random
import re
import ssl
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any, TypeVar

import grpc
import httpx
import numpy as np
from google.protobuf import json_format
from grpc_health.v1 import health_pb2, health_pb2_grpc

from service.core.transform import Transform
from service.proto import graspd_pb2, graspd_pb2_grpc

DEFAULT_TIMEOUT_S = 30.0
# graspd's overload refusal over gRPC says when to come back in its message ("... retry after 1 s or on
# another replica"): the counterpart of REST's Retry-After header, which gRPC has no standard slot for.
GRPC_RETRY_AFTER = re.compile(r"retry after (\d+(?:\.\d+)?) s")
RETRY_AFTER_METADATA = "retry-after"
# grpc-core's detail for a stream the peer reset ("Stream removed (RST_STREAM (Received RST_STREAM ...")
GRPC_STREAM_RESET = "RST_STREAM"
T = TypeVar("T")


class PlanError(Exception):
    def __init__(
        self,
        code: str,
        message: str,
        *,
        field: str = "",
        http_status: int | None = None,
        request_id: str | None = None,
        retry_after_s: float | None = None,
    ) -> None:
        super().__init__(f"{code}: {message}")
        self.code = code
        self.message = message
        self.field = field
        self.http_status = http_status
        self.request_id = request_id
        self.retry_after_s = retry_after_s  # when the server asked to be tried again, s (None: it did not say)


def parse_retry_after(value: str | None) -> float | None:
    """``Retry-After`` in seconds (graspd sends delta-seconds); None when absent or not a number of seconds."""
    if value is None:
        return None
    try:
        seconds = float(value.strip())
    except ValueError:
        return None
    return seconds if seconds >= 0 else None


@dataclass
class RetryPolicy:
    """Which failed plans to try again, and when; the call's timeout bounds all tries together.

    Retried: a refusal because the replica is full (HTTP 429, or ``RESOURCE_EXHAUSTED`` with a retry
    time: over gRPC graspd says "retry after N s"), after the server's retry time plus a back-off; and
    ``UNAVAILABLE`` / HTTP 502 / 503 / a failed connection / a gRPC stream reset mid-call (a replica
    dying, draining or not yet up: the balancer or the next try reaches another one), after the
    back-off alone. The back-off is "full
    jitter": uniform in [0, min(max_backoff_s, backoff_s * 2**retry)], so clients refused together do
    not come back together. A try that could not finish before the deadline is not started.
    """

    max_attempts: int = 20  # the first try included
    backoff_s: float = 0.05
    max_backoff_s: float = 1.0
    seed: int | None = None
    rng: random.Random = field(init=False, repr=False)

    def __post_init__(self) -> None:
        if self.max_attempts < 1 or self.backoff_s < 0 or self.max_backoff_s < 0:
            raise ValueError(
                f"RetryPolicy: max_attempts >= 1 and back-offs >= 0, got {self.max_attempts}, "
                f"{self.backoff_s}, {self.max_backoff_s}"
            )
        self.rng = random.Random(self.seed)

    @staticmethod
    def retryable(error: PlanError) -> bool:
        if error.http_status == 429 or error.http_status in (502, 503):
            return True
        if error.code == "RESOURCE_EXHAUSTED":
            return error.retry_after_s is not None  # full; without a retry time: over a limit, retrying is useless
        if error.code == "INTERNAL" and GRPC_STREAM_RESET in error.message:
            # A replica that died mid-plan behind a proxy: graspd sends its response headers when the call
            # starts, so nginx cannot retry it elsewhere and resets the stream; the plan never ran to the end.
            return True
        return error.code == "UNAVAILABLE"

    def delay_s(self, retry: int, error: PlanError) -> float:
        """Seconds to wait before retry number ``retry`` (0 for the first) after ``error``."""
        backoff = self.rng.uniform(0.0, min(self.max_backoff_s, self.backoff_s * 2**retry))
        return (error.retry_after_s or 0.0) + backoff

    def call(
        self,
        attempt: Callable[[float], T],
        timeout_s: float,
        *,
        on_retry: Callable[[PlanError], None] | None = None,
        sleep: Callable[[float], None] = time.sleep,
        clock: Callable[[], float] = time.monotonic,
    ) -> T:
        """``attempt(seconds_left)`` until it returns, raises what is not retryable, runs out of tries or
        of time (then the last error is raised); ``on_retry(error)`` before each wait."""
        deadline = clock() + timeout_s
        tries = 0
        while True:
            tries += 1
            try:
                return attempt(max(deadline - clock(), 1e-3))
            except PlanError as error:
                if not self.retryable(error) or tries >= self.max_attempts:
                    raise
                delay = self.delay_s(tries - 1, error)
                if clock() + delay >= deadline:
                    raise
                if on_retry is not None:
                    on_retry(error)
                sleep(delay)


def grpc_plan_error(exc: grpc.RpcError) -> PlanError:
    """A failed gRPC call as ``PlanError``: code, detail, the field it names, request id, retry time."""
    detail = exc.details() or ""
    trailing = exc.trailing_metadata() if hasattr(exc, "trailing_metadata") else None
    retry_after = parse_retry_after(_metadata_value(trailing, RETRY_AFTER_METADATA))
    if retry_after is None and exc.code() == grpc.StatusCode.RESOURCE_EXHAUSTED:
        match = GRPC_RETRY_AFTER.search(detail)
        retry_after = float(match.group(1)) if match else None
    return PlanError(
        exc.code().name,
        detail,
        field=detail.split(":", 1)[0] if ":" in detail else "",
        request_id=_metadata_value(trailing, "x-request-id"),
        retry_after_s=retry_after,
    )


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


def _box(value: Any) -> Any:
    if not isinstance(value, dict):
        return value
    return {key: _vec(v) if key in ("lower", "upper") else v for key, v in value.items()}


def normalize_options(options: dict[str, Any] | None) -> dict[str, Any]:
    """Vectors given as [x, y, z] -> {"x", "y", "z"} (the wire form): the workspace and the
    sampling reach limit (``approach_axis``, ``reachable_box``); copies."""
    options = dict(options or {})
    if "workspace" in options:
        options["workspace"] = _box(options["workspace"])
    if isinstance(options.get("sampling"), dict):
        sampling = dict(options["sampling"])
        if "approach_axis" in sampling:
            sampling["approach_axis"] = _vec(sampling["approach_axis"])
        if "reachable_box" in sampling:
            sampling["reachable_box"] = _box(sampling["reachable_box"])
        options["sampling"] = sampling
    return options


def _b64(data: bytes) -> str:
    return base64.b64encode(data).decode("ascii")


@dataclass(frozen=True)
class DepthInput:
    """A depth image to send instead of points: ``image`` (H, W) uint16 (units of
    ``depth_scale`` m, default the server's 0.001) or float32 (m), ``intrinsics`` (fx, fy,
    cx, cy in pixels, OpenCV convention: pixel (u, v)'s centre at integer coordinates), an
    optional registered (H, W, 3) uint8 ``rgb``."""

    image: np.ndarray
    fx: float
    fy: float
    cx: float
    cy: float
    depth_scale: float | None = None
    rgb: np.ndarray | None = None

    def fields(self) -> dict[str, Any]:
        """The ``DepthImage`` message's fields as ProtoJSON (bytes as base64), for both transports."""
        image = np.asarray(self.image)
        if image.ndim != 2 or image.dtype not in (np.uint16, np.float32):
            raise ValueError(f"depth image must be (H, W) uint16 or float32, got {image.shape} {image.dtype}")
        encoding = "UINT16" if image.dtype == np.uint16 else "FLOAT32"
        height, width = image.shape
        fields: dict[str, Any] = {
            "data": _b64(image.astype(image.dtype.newbyteorder("<")).tobytes()),
            "encoding": encoding,
            "intrinsics": {
                "fx": self.fx,
                "fy": self.fy,
                "cx": self.cx,
                "cy": self.cy,
                "width": width,
                "height": height,
            },
        }
        fields["intrinsics"].update(width=width, height=height)
        if self.depth_scale is not None:
            fields["depth_scale"] = self.depth_scale
        if self.rgb is not None:
            fields["rgb"] = _b64(np.asarray(self.rgb, dtype=np.uint8).tobytes())
        return fields


def wire_target(target: dict[str, Any]) -> dict[str, Any]:
    """A target ({"point": [x, y, z]}, {"object_id": N}, {"pixel": [u, v]} or {"mask": (H, W)
    bool array}, optionally "max_distance") in the wire form (ProtoJSON, bytes as base64); copies."""
    target = dict(target)
    if "point" in target:
        target["point"] = _vec(target["point"])
    if isinstance(target.get("pixel"), (list, tuple)):
        u, v = target["pixel"]
        target["pixel"] = {"u": int(u), "v": int(v)}
    if isinstance(target.get("mask"), np.ndarray):
        target["mask"] = _b64(np.asarray(target["mask"]).astype(np.uint8).tobytes())
    return target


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
        retry: RetryPolicy | None = None,
    ) -> None:
        self.timeout = timeout
        self.api_key = api_key
        self.retry = retry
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
        points: np.ndarray | None,
        options: dict[str, Any] | None = None,
        *,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
        rgb: np.ndarray | None = None,
        target: dict[str, Any] | None = None,
        depth: DepthInput | None = None,
    ) -> graspd_pb2.PlanRequest:
        cloud = graspd_pb2.PointCloud()
        if depth is not None:  # ProtoJSON: bytes fields as base64
            json_format.ParseDict(depth.fields(), cloud.depth)
        if points is not None:
            cloud.points = points_bytes(points)
        if rgb is not None:
            cloud.rgb = np.asarray(rgb, dtype=np.uint8).tobytes()
        if frame is not None:
            cloud.frame = frame
        if camera_pose is not None:
            json_format.ParseDict(_wire_pose(camera_pose), cloud.camera_pose)
        request = graspd_pb2.PlanRequest(cloud=cloud)
        json_format.ParseDict(normalize_options(options), request.options)
        if target is not None:
            json_format.ParseDict(wire_target(target), request.target)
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
        """Plan over gRPC; ``timeout`` (s, the client's by default) is the deadline of the whole call,
        retries included."""
        response = self.plan_message(self.request(points, options, **cloud), timeout=timeout, request_id=request_id)
        return json_format.MessageToDict(
            response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
        )

    def plan_message(
        self, request: graspd_pb2.PlanRequest, *, timeout: float | None = None, request_id: str | None = None
    ) -> graspd_pb2.PlanResponse:
        """One ``Plan`` RPC with a ready-made request (retried by ``retry``); ``PlanError`` on failure."""
        metadata = self.metadata(request_id)

        def attempt(seconds_left: float) -> graspd_pb2.PlanResponse:
            try:
                response, call = self.stub.Plan.with_call(request, timeout=seconds_left, metadata=metadata)
            except grpc.RpcError as exc:
                error = grpc_plan_error(exc)
                self.last_request_id = error.request_id
                raise error from None
            self.last_request_id = _metadata_value(call.initial_metadata(), "x-request-id")
            return response

        timeout_s = timeout or self.timeout
        return attempt(timeout_s) if self.retry is None else self.retry.call(attempt, timeout_s)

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
        retry: RetryPolicy | None = None,
    ) -> None:
        self.retry = retry
        headers = {"x-api-key": api_key} if api_key else {}
        context = ssl_context(tls_ca, tls_cert, tls_key)
        # Without TLS files httpx's own default: certifi's CAs for an https:// URL.
        verify: ssl.SSLContext | bool = context if context is not None else True
        self.http = httpx.Client(base_url=base_url, timeout=timeout, headers=headers, verify=verify)
        self.timeout = timeout
        self.last_request_id: str | None = None

    def plan(
        self,
        points: np.ndarray | None,
        options: dict[str, Any] | None = None,
        *,
        timeout: float | None = None,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
        rgb: np.ndarray | None = None,
        request_id: str | None = None,
        target: dict[str, Any] | None = None,
        depth: DepthInput | None = None,
    ) -> dict[str, Any]:
        cloud: dict[str, Any] = {}
        if points is not None:
            cloud["points"] = _b64(points_bytes(points))
        if depth is not None:
            cloud["depth"] = depth.fields()
        if rgb is not None:
            cloud["rgb"] = _b64(np.asarray(rgb, dtype=np.uint8).tobytes())
        if frame is not None:
            cloud["frame"] = frame
        if camera_pose is not None:
            cloud["camera_pose"] = _wire_pose(camera_pose)
        body: dict[str, Any] = {"cloud": cloud}
        if options:
            body["options"] = normalize_options(options)
        if target is not None:
            body["target"] = wire_target(target)
        headers = {"x-request-id": request_id} if request_id else None
        return self.post_plan(json.dumps(body).encode(), "application/json", timeout=timeout, headers=headers)

    def post_plan(
        self,
        content: bytes,
        content_type: str,
        *,
        timeout: float | None = None,
        params: dict[str, str] | None = None,
        headers: dict[str, str] | None = None,
    ) -> dict[str, Any]:
        """``POST /v1/plan`` with a ready-made body (retried by ``retry``, ``timeout`` bounding all tries)."""
        all_headers = {"content-type": content_type, **(headers or {})}

        def attempt(seconds_left: float) -> dict[str, Any]:
            try:
                response = self.http.post(
                    "/v1/plan", content=content, params=params, headers=all_headers, timeout=seconds_left
                )
            except httpx.TransportError as exc:
                if self.retry is None or isinstance(exc, httpx.TimeoutException):
                    raise
                # Refused or reset: the replica is gone or going; as gRPC's UNAVAILABLE, worth another try.
                raise PlanError("UNAVAILABLE", f"{self.http.base_url}: {exc}") from exc
            return self._check(response)

        timeout_s = timeout or self.timeout
        return attempt(timeout_s) if self.retry is None else self.retry.call(attempt, timeout_s)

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
            return self._check(response)
        return self.post_plan(data, content_type, timeout=timeout, params=params or None)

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
            retry_after_s=parse_retry_after(response.headers.get("retry-after")),
        )

    def close(self) -> None:
        self.http.close()

    def __enter__(self) -> RestClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()
