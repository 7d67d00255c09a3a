"""A Python client for graspd over either transport, with timeouts and retries.

``PlanningClient(target)`` wraps ``client.graspd_client.GrpcClient`` (target
``host:port`` or ``grpc://host:port``) or ``RestClient`` (target ``http(s)://...``)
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
raises ``PlanError`` at once, with the server's ``field: message``.
"""

from __future__ import annotations

import time
from pathlib import Path
from typing import Any, Callable

import numpy as np

from client.graspd_client import DEFAULT_TIMEOUT_S, GrpcClient, PlanError, RestClient
from service.core.cloud_io import decode_file

RETRYABLE = frozenset({"UNAVAILABLE", "DEADLINE_EXCEEDED", "ABORTED"})


def load_cloud(cloud: Any) -> tuple[np.ndarray, np.ndarray | None]:
    """(points (N, 3) float32, rgb (N, 3) uint8 or None) from an array, an Open3D cloud or a file."""
    if isinstance(cloud, (str, Path)):
        return load_cloud_file(Path(cloud))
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
        timeout: float = DEFAULT_TIMEOUT_S,
        retries: int = 3,
        backoff_s: float = 0.5,
        sleep: Callable[[float], None] = time.sleep,
    ) -> None:
        self.target = target
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.backoff_s = float(backoff_s)
        self._sleep = sleep
        if target.startswith(("http://", "https://")):
            self.transport = "rest"
            self.client: GrpcClient | RestClient = RestClient(target, timeout=self.timeout)
        else:
            self.transport = "grpc"
            self.client = GrpcClient(target.removeprefix("grpc://"), timeout=self.timeout)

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

    def _with_retries(self, call: Callable[[], dict[str, Any]]) -> dict[str, Any]:
        attempt = 0
        while True:
            try:
                return call()
            except PlanError as exc:
                if exc.code not in RETRYABLE or attempt >= self.retries:
                    raise
            except Exception as exc:  # connection refused / reset, read timeouts (httpx)
                if not _is_transport_error(exc) or attempt >= self.retries:
                    raise PlanError("UNAVAILABLE", f"{self.target}: {exc}") from exc
            self._sleep(self.backoff_s * 2**attempt)
            attempt += 1

    def ready(self) -> bool:
        try:
            if isinstance(self.client, RestClient):
                return self.client.ready()
            return self.client.health(timeout=min(self.timeout, 5.0)) == "SERVING"
        except Exception:
            return False

    def close(self) -> None:
        self.client.close()

    def __enter__(self) -> PlanningClient:
        return self

    def __exit__(self, *exc_info: Any) -> None:
        self.close()


def _is_transport_error(exc: Exception) -> bool:
    try:
        import httpx

        return isinstance(exc, httpx.TransportError)
    except ImportError:  # pragma: no cover
        return False
