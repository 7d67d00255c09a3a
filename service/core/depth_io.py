"""Depth images on the wire (``cloud.depth``): decode, validate and deproject.

RGB-D cameras give an organised depth image and intrinsics, not a cloud: ROS's
``sensor_msgs/Image`` + ``CameraInfo``, a RealSense's uint16 depth with its depth
scale. graspd deprojects it itself (pinhole model, OpenCV optical frame: x right,
y down, z forward), vectorised, skipping invalid depth (0, NaN, inf, negative), and
keeps each point's pixel so a target can be a pixel or a mask of the same image.

Every decoder raises ``InvalidArgument`` naming the request field.
"""

from __future__ import annotations

import io
from dataclasses import dataclass

import numpy as np
from PIL import Image

from service.core.errors import InvalidArgument

ENCODINGS: dict[str, np.dtype] = {"UINT16": np.dtype("<u2"), "FLOAT32": np.dtype("<f4")}
DEFAULT_DEPTH_SCALE = 0.001  # m per unit of a uint16 image: the RealSense and Kinect default
MAX_SIDE = 8192  # pixels; larger is not a depth camera


@dataclass(frozen=True)
class Intrinsics:
    """Pinhole intrinsics in pixels of an image ``width`` x ``height``."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int

    def validate(self, field: str = "cloud.depth.intrinsics") -> None:
        for name in ("width", "height"):
            value = getattr(self, name)
            if not 1 <= value <= MAX_SIDE:
                raise InvalidArgument(f"{field}.{name}", f"must be in [1, {MAX_SIDE}] pixels, got {value}")
        for name in ("fx", "fy"):
            value = getattr(self, name)
            if not np.isfinite(value) or value <= 0:
                raise InvalidArgument(f"{field}.{name}", f"must be a focal length > 0 in pixels, got {value}")
        for name, side in (("cx", self.width), ("cy", self.height)):
            value = getattr(self, name)
            if not np.isfinite(value) or not -side <= value <= 2 * side:
                raise InvalidArgument(
                    f"{field}.{name}", f"must be a principal point near the image ([-{side}, {2 * side}]), got {value}"
                )


@dataclass(frozen=True)
class DepthImage:
    depth: np.ndarray  # (H, W) float32, metres; invalid pixels are 0 or non-finite
    intrinsics: Intrinsics
    rgb: np.ndarray | None = None  # (H, W, 3) uint8, registered to the depth


@dataclass(frozen=True)
class Deprojected:
    """The valid pixels of a depth image as points in the camera's optical frame."""

    points: np.ndarray  # (N, 3) float32, m
    pixels: np.ndarray  # (N,) int64 row-major pixel index (v * width + u) of each point
    rgb: np.ndarray | None  # (N, 3) uint8


def depth_from_bytes(
    data: bytes, encoding: str, depth_scale: float | None, intrinsics: Intrinsics, field: str = "cloud.depth"
) -> np.ndarray:
    """Row-major little-endian ``encoding`` values -> (H, W) float32 metres."""
    intrinsics.validate(f"{field}.intrinsics")
    if encoding not in ENCODINGS:
        raise InvalidArgument(f"{field}.encoding", f"must be one of {list(ENCODINGS)}, got {encoding!r}")
    dtype = ENCODINGS[encoding]
    expected = intrinsics.width * intrinsics.height * dtype.itemsize
    if len(data) != expected:
        raise InvalidArgument(
            f"{field}.data",
            f"{len(data)} bytes, expected width x height x {dtype.itemsize} = {intrinsics.width} x "
            f"{intrinsics.height} x {dtype.itemsize} = {expected} for {encoding}",
        )
    raw = np.frombuffer(data, dtype=dtype).reshape(intrinsics.height, intrinsics.width)
    if encoding == "FLOAT32":
        if depth_scale is not None:
            raise InvalidArgument(f"{field}.depth_scale", "only for UINT16 images; FLOAT32 depth is in metres")
        return raw.astype(np.float32)
    scale = DEFAULT_DEPTH_SCALE if depth_scale is None else float(depth_scale)
    if not np.isfinite(scale) or not 0 < scale <= 1:
        raise InvalidArgument(f"{field}.depth_scale", f"must be metres per unit in (0, 1], got {scale}")
    return (raw.astype(np.float32) * np.float32(scale)).astype(np.float32)


def rgb_image_from_bytes(data: bytes, intrinsics: Intrinsics, field: str = "cloud.depth.rgb") -> np.ndarray | None:
    """H*W*3 uint8 values -> (H, W, 3) uint8; empty means no colour."""
    if len(data) == 0:
        return None
    expected = 3 * intrinsics.width * intrinsics.height
    if len(data) != expected:
        raise InvalidArgument(field, f"{len(data)} bytes, expected 3 per pixel = {expected}")
    return np.frombuffer(data, dtype=np.uint8).reshape(intrinsics.height, intrinsics.width, 3)


def deproject(image: DepthImage) -> Deprojected:
    """The valid pixels as camera-frame points: x = (u - cx) z / fx, y = (v - cy) z / fy."""
    k = image.intrinsics
    z = image.depth.reshape(-1)
    valid = np.flatnonzero(np.isfinite(z) & (z > 0))
    u = (valid % k.width).astype(np.float32)
    v = (valid // k.width).astype(np.float32)
    zv = z[valid]
    points = np.column_stack([(u - k.cx) * zv / k.fx, (v - k.cy) * zv / k.fy, zv]).astype(np.float32)
    rgb = image.rgb.reshape(-1, 3)[valid] if image.rgb is not None else None
    return Deprojected(points, valid.astype(np.int64), rgb)


def pixel_point(image: DepthImage, u: int, v: int, search: int = 10, field: str = "target.pixel") -> np.ndarray:
    """(3,) the camera-frame point at pixel (u, v), or at the nearest valid pixel within ``search``
    pixels (a click on an object's edge often lands on a hole)."""
    k = image.intrinsics
    if not (0 <= u < k.width and 0 <= v < k.height):
        raise InvalidArgument(field, f"({u}, {v}) is outside the {k.width} x {k.height} image")
    lo_v, hi_v, lo_u, hi_u = (
        max(v - search, 0),
        min(v + search + 1, k.height),
        max(u - search, 0),
        min(u + search + 1, k.width),
    )
    window = image.depth[lo_v:hi_v, lo_u:hi_u]
    vv, uu = np.nonzero(np.isfinite(window) & (window > 0))
    if len(vv) == 0:
        raise InvalidArgument(field, f"no valid depth within {search} pixels of ({u}, {v})")
    nearest = int(np.argmin((vv + lo_v - v) ** 2 + (uu + lo_u - u) ** 2))
    pv, pu = int(vv[nearest] + lo_v), int(uu[nearest] + lo_u)
    z = float(image.depth[pv, pu])
    return np.array([(pu - k.cx) * z / k.fx, (pv - k.cy) * z / k.fy, z])


PNG_MAGIC = b"\x89PNG\r\n\x1a\n"
NPY_MAGIC = b"\x93NUMPY"
SIXTEEN_BIT_MODES = ("I;16", "I;16B", "I;16L", "I")  # Pillow's modes of a 16-bit grey PNG


def depth_from_file(data: bytes, field: str = "body") -> tuple[np.ndarray, str]:
    """A depth image file -> ((H, W) raw values, encoding): a 16-bit grey PNG (a RealSense's
    and ROS's depth frames saved as images, in units of a depth scale) or an .npy (H, W)
    uint16 or float32 array."""
    if data.startswith(PNG_MAGIC):
        try:
            with Image.open(io.BytesIO(data)) as image:
                mode = image.mode
                if mode not in SIXTEEN_BIT_MODES:
                    raise InvalidArgument(
                        field, f"a depth PNG must be 16-bit greyscale (units of depth_scale), got mode {mode}"
                    )
                values = np.asarray(image, dtype=np.int64 if mode == "I" else None)
        except (OSError, SyntaxError) as exc:  # Pillow's errors for a corrupt or truncated file
            raise InvalidArgument(field, f"not a readable PNG: {exc}") from None
        if values.min(initial=0) < 0 or values.max(initial=0) > 65535:
            raise InvalidArgument(field, "a depth PNG's values must be 16-bit (0 to 65535)")
        return values.astype("<u2"), "UINT16"
    if data.startswith(NPY_MAGIC):
        try:
            array = np.load(io.BytesIO(data), allow_pickle=False)
        except ValueError as exc:
            raise InvalidArgument(field, f"not a readable .npy: {exc}") from None
        if array.ndim != 2 or array.dtype.kind not in "uf" or array.dtype.itemsize not in (2, 4):
            raise InvalidArgument(
                field, f"a depth .npy must be (H, W) uint16 or float32, got {array.shape} {array.dtype}"
            )
        encoding = "UINT16" if array.dtype.kind == "u" and array.dtype.itemsize == 2 else "FLOAT32"
        return array.astype("<u2" if encoding == "UINT16" else "<f4"), encoding
    raise InvalidArgument(field, "a depth image must be a 16-bit PNG or an (H, W) .npy")


def mask_from_bytes(data: bytes, intrinsics: Intrinsics, field: str = "target.mask") -> np.ndarray:
    """H*W uint8 values (non-zero = in the mask) -> (H, W) bool."""
    expected = intrinsics.width * intrinsics.height
    if len(data) != expected:
        raise InvalidArgument(field, f"{len(data)} bytes, expected one per pixel = {expected}")
    mask = np.frombuffer(data, dtype=np.uint8).reshape(intrinsics.height, intrinsics.width) != 0
    if not mask.any():
        raise InvalidArgument(field, "the mask is empty (no non-zero pixel)")
    return mask


__all__ = [
    "DEFAULT_DEPTH_SCALE",
    "ENCODINGS",
    "DepthImage",
    "Deprojected",
    "Intrinsics",
    "deproject",
    "depth_from_bytes",
    "depth_from_file",
    "mask_from_bytes",
    "pixel_point",
    "rgb_image_from_bytes",
]
