"""A Python client for graspd over either transport, with timeouts and retries.

``PlanningClient(target)`` wraps ``client.graspd_client.GrpcClient`` (target
``host:port``, ``grpc://host:port``, or ``grpcs://host:port`` for TLS checked
against the system's trust store) or ``RestClient`` (target ``http(s)://...``)
and takes a cloud in any of the usual forms (``load_cloud``):

- a numpy array (N, 3) (or (N, >=3): the first three columns), metres;
- an Open3D cloud, legacy ``open3d.geometry.PointCloud`` or tensor
  ``open3d.t.geometry.PointCloud`` (colours are sent along when present);
- a path to a ``.npy`` / ``.npz`` (first array) / ``.ply`` / ``.pcd`` / ``.xyz``
  / ``.txt`` / ``.csv`` file (PLY and PCD parsed by the service's own decoders,
  ``service.core.cloud_io``, so what the client reads is what the server would).

``plan`` returns the ``PlanResponse`` as a dict with proto field names (see
``proto/graspd/v1/graspd.proto``: metres, quaternions x, y, z, w, grasp frame x =
approach, y = closing). A call that fails with ``UNAVAILABLE`` (also: a server
warming up), ``DEADLINE_EXCEEDED`` or ``ABORTED``, or with a connection error, is
retried ``retries`` times with exponential back-off (``backoff_s`` x 1, 2, 4 ...);
anything else (``INVALID_ARGUMENT``, ``RESOURCE_EXHAUSTED``: over a server limit)
raises ``PlanError`` at once, with the server's ``field: message``. So does a TLS
handshake that fails: the same certificates fail the same way on every try.

For a guarded server pass ``api_key`` and the TLS files ``tls_ca``, ``tls_cert``,
``tls_key`` (``client.credentials``): they go to whichever transport the target
picks; with TLS files a REST target is reached over ``https://`` and gRPC over
``grpc.ssl_channel_credentials``. The files are read when the client is made, so
a wrong path raises ``CredentialsError`` there rather than at the first plan.
"""

from __future__ import annotations

import ssl
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any, TypeVar

import grpc
import httpx
import numpy as np

from client.credentials import Credentials
from client.graspd_client import DEFAULT_TIMEOUT_S, GrpcClient, PlanError, RestClient
from service.core.cloud_io import decode_file

RETRYABLE = frozenset({"UNAVAILABLE", "DEADLINE_EXCEEDED", "ABORTED"})
READY_TIMEOUT_S = 5.0  # one readiness probe, at most

T = TypeVar("T")


def load_cloud(cloud: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3) float32, rgb (N, 3) uint8 or None) from an array, a ``(points, rgb)``
    pair (rgb uint8 0-255 or floats in [0, 1]), an Open3D cloud or a file."""
    if isinstance(cloud, (str, Path)):
        return load_cloud_file(Path(cloud))
    if isinstance(cloud, tuple) and len(cloud) == 2:
        points, rgb = _as_points(cloud[0]), _as_rgb(cloud[1])
        if rgb is not None and len(rgb) != len(points):
            raise ValueError(f"cloud: {len(points)} points but {len(rgb)} colours")
        return points, rgb
    if hasattr(cloud, "point") and hasattr(cloud.point, "positions"):  # open3d.t.geometry.PointCloud
        points = cloud.point.positions.numpy()
        rgb = cloud.point.colors.numpy() if "colors" in cloud.point else None
        return _as_points(points), _as_rgb(rgb)
    if hasattr(cloud, "points") and hasattr(cloud, "has_colors"):  # open3d.geometry.PointCloud
        points = np.asarray(cloud.points)
        rgb = np.asarray(cloud.colors) if cloud.has_colors() else None
        return _as_points(points), _as_rgb(rgb)
    return _as_points(np.asarray(cloud)), None


def _as_points(array: np.ndarray) -> np.ndarray:
    array = np.asarray(array)
    if array.ndim != 2 or array.shape[1] < 3:
        raise ValueError(f"cloud: expected an (N, 3) array of xyz in metres, got shape {array.shape}")
    return np.ascontiguousarray(array[:, :3], dtype=np.float32)


def _as_rgb(colors: np.ndarray | None) -> np.ndarray | None:
    if colors is None or len(colors) == 0:
        return None
    colors = np.asarray(colors)
    if colors.dtype.kind == "f":  # Open3D keeps colours as floats in [0, 1]
        colors = np.clip(np.round(colors * 255.0), 0, 255)
    return colors.astype(np.uint8)[:, :3]


def load_cloud_file(path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    suffix = path.suffix.lower()
    if suffix == ".npz":
        with np.load(path) as archive:
            return _as_points(archive[archive.files[0]]), None
    if suffix in (".xyz", ".txt", ".csv"):
        return _as_points(np.loadtxt(path, delimiter="," if suffix == ".csv" else None, ndmin=2)), None
    decoded = decode_file(path.read_bytes(), filename=path.name, field=str(path))
    return decoded.points, decoded.rgb


class PlanningClient:
    """``with PlanningClient("127.0.0.1:50051") as client: client.plan("scene.ply")``."""

    def __init__(
        self,
        target: str = "127.0.0.1:50051",
        *,
        api_key: str | None = None,
        tls_ca: str | None = None,
        tls_cert: str | None = None,
        tls_key: str | None = None,
        timeout: float = DEFAULT_TIMEOUT_S,
        retries: int = 3,
        backoff_s: float = 0.5,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.credentials = Credentials(api_key, tls_ca, tls_cert, tls_key).check()
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.backoff_s = float(backoff_s)
        self._sleep = sleep
        if target.startswith(("http://", "https://")):
            self.transport = "rest"
            self.target = self.credentials.rest_url(target)
            self.client: GrpcClient | RestClient = RestClient(
                self.target, timeout=self.timeout, **self.credentials.client_kwargs()
            )
        else:
            self.transport = "grpc"
            self.target = target
            address = target.removeprefix("grpcs://").removeprefix("grpc://")
            self.client = GrpcClient(
                address, timeout=self.timeout, tls=target.startswith("grpcs://"), **self.credentials.client_kwargs()
            )

    def plan(
        self,
        cloud: Any,
        options: dict[str, Any] | None = None,
        *,
        frame: str | None = None,
        camera_pose: dict[str, Any] | None = None,
        timeout: float | None = None,
    ) -> dict[str, Any]:
        """Plan grasps for ``cloud`` (see ``load_cloud``); ``camera_pose`` is T_frame_camera as
        ``{"position": [x, y, z] or {...}, "orientation": [x, y, z, w] or {...}}``."""
        points, rgb = load_cloud(cloud)
        return self._with_retries(
            lambda: self.client.plan(
                points, options, timeout=timeout or self.timeout, frame=frame, camera_pose=camera_pose, rgb=rgb
            )
        )

    def _with_retries(self, call: Callable[[], T]) -> T:
        attempt = 0
        while True:
            try:
                return call()
            except PlanError as exc:
                if exc.code not in RETRYABLE or attempt >= self.retries or _is_handshake_failure(exc):
                    raise
            except Exception as exc:  # connection refused / reset, read timeouts, TLS (httpx)
                if not isinstance(exc, httpx.TransportError) or attempt >= self.retries or _caused_by_ssl(exc):
                    raise PlanError("UNAVAILABLE", f"{self.target}: {exc}") from exc
            self._sleep(self.backoff_s * 2**attempt)
            attempt += 1

    def check_ready(self) -> None:
        """Return once the server answers ready (gRPC health SERVING, REST ``/readyz`` 200), retried like
        a plan; else raise ``PlanError`` with why (down, warming up, a TLS or connection failure)."""
        self._with_retries(self._ready_once)

    def _ready_once(self) -> None:
        timeout = min(self.timeout, READY_TIMEOUT_S)
        if isinstance(self.client, RestClient):
            status = self.client.http.get("/readyz", timeout=timeout).status_code
            if status != 200:
                raise PlanError("UNAVAILABLE", f"{self.target}: not ready (GET /readyz: HTTP {status})")
            return
        try:
            serving = self.client.health(timeout=timeout)
        except grpc.RpcError as exc:
            raise PlanError(exc.code().name, f"{self.target}: {exc.details() or ''}") from None
        if serving != "SERVING":
            raise PlanError("UNAVAILABLE", f"{self.target}: not ready (health {serving})")

    def ready(self) -> bool:
        """One readiness probe, no retries."""
        try:
            self._ready_once()
        except (PlanError, httpx.HTTPError):
            return False
        return True

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> PlanningClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()


def _is_handshake_failure(error: PlanError) -> bool:
    """gRPC's UNAVAILABLE for a TLS handshake that failed (untrusted server certificate, a TLS client
    to a plaintext server): the channel's detail says so."""
    return error.code == "UNAVAILABLE" and "handshake failed" in error.message.lower()


def _caused_by_ssl(exc: BaseException) -> bool:
    """An httpx error raised from an ``ssl.SSLError`` (certificate verification, protocol mismatch)."""
    seen: set[int] = set()
    cause: BaseException | None = exc
    while cause is not None and id(cause) not in seen:
        if isinstance(cause, ssl.SSLError):
            return True
        seen.add(id(cause))
        cause = cause.__cause__ or cause.__context__
    return False
