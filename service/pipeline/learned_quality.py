"""Learned grasp quality: the closing-region crop and the network's call.

The PointNet grasp-quality network (PointNet grasp-quality paper, Sec. 4) scores
the points that lie inside a grasp's closing region. ``closing_region_points``
is the one function that makes that input, for the dataset generator
(``models.pointnet_grasp.dataset``) and for serving alike, so training and
serving see the same numbers. numpy and scipy only: the serving path never
imports torch.

Closing region (the box the two finger pads sweep as they close), in the grasp
frame (x = approach, y = closing, z = x × y, origin between the fingertips; see
``service.core.gripper``), from the grasp's own opening ``width``:

- x in [-pad_length, 0]: from the fingertips back over the contact pads
  (Baxter: 0.037 m). Contacts sit ``depth`` <= pad_length behind the tips.
- y in [-width/2, +width/2]: between the pads' inner faces.
- z in [-finger_breadth/2, +finger_breadth/2]: the pads' half-height
  (Baxter: 0.021 m).

The points inside are expressed in the grasp frame, divided by ``scale``
(``CROP.scale`` = 0.03 m, about half the Baxter's 0.0577 m opening, so the
coordinates are O(1); a fixed length, not the grasp's width, so the network
still sees how wide the object is), and resampled to ``num_points`` without
any randomness: with n >= N points inside, every (n/N)-th point in scene order
(a uniform thinning, since a voxel-grid cloud is spatially ordered); with
0 < n < N, the n points repeated cyclically (PointNet's max-pool does not see
repeats). So the same input always gives the same crop, whatever else is in the
batch. Grasps with no point inside get all zeros and count 0.

``CROP.preprocessing()`` is what goes into the shipped ``model.json``
("preprocessing"); ``CropParams.from_preprocessing`` reads it back at serving.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numpy as np

from service.core.arrays import in_box
from service.core.grasp import LEARNED_CLASSES, GraspBatch
from service.core.gripper import GripperGeometry


@dataclass(frozen=True)
class CropParams:
    """The crop's knobs; the defaults are what the shipped model was trained with."""

    num_points: int = 256
    scale: float = 0.03  # m; local coordinates are divided by it

    def preprocessing(self) -> dict[str, Any]:
        """The model card's ``preprocessing`` entry (JSON-able)."""
        return {
            "crop": "closing_region",
            "frame": "grasp (x approach, y closing, z = x cross y, origin between the fingertips)",
            "region": "x in [-pad_length, 0], |y| <= width/2, |z| <= finger_breadth/2 (gripper geometry, grasp width)",
            "resample": "n >= N: every (n/N)-th point in scene order; 0 < n < N: cyclic repeat; n = 0: zeros",
            "source_points": "observed points above the table (table frame, after filtering and outlier removal)",
            **asdict(self),
        }

    @classmethod
    def from_preprocessing(cls, preprocessing: dict[str, Any]) -> CropParams:
        """Read the knobs back from a model card; a card that names another crop is refused."""
        crop = preprocessing.get("crop", "closing_region")
        if crop != "closing_region":
            raise ValueError(f"model.json preprocessing.crop: {crop!r} is not 'closing_region'")
        defaults = cls()
        return cls(
            num_points=int(preprocessing.get("num_points", defaults.num_points)),
            scale=float(preprocessing.get("scale", defaults.scale)),
        )


CROP = CropParams()


def _region_bounds(gripper: GripperGeometry) -> tuple[float, float]:
    """(pad length along x, pad half-height along z), m."""
    return gripper.pad_length, gripper.finger_breadth / 2


def closing_region_points(
    points: np.ndarray,
    grasps: GraspBatch,
    gripper: GripperGeometry,
    num_points: int = CROP.num_points,
    scale: float = CROP.scale,
) -> tuple[np.ndarray, np.ndarray]:
    """The points inside each grasp's closing region, in its grasp frame.

    ``points``: (P, 3) observed points in the frame the grasps are in (the
    pipeline's table frame), m. ``grasps``: B grasps (positions, rotations,
    widths are read). Returns ``crops`` (B, num_points, 3) float32, grasp-frame
    coordinates / ``scale``, and ``counts`` (B,) int64, how many distinct points
    were inside (0: the crop is all zeros). See the module docstring.
    """
    n = len(grasps)
    crops = np.zeros((n, num_points, 3), dtype=np.float32)
    counts = np.zeros(n, dtype=np.int64)
    points = np.asarray(points, dtype=np.float64)
    if n == 0 or len(points) == 0:
        return crops, counts
    pad, half_z = _region_bounds(gripper)
    R, origin, half_w = grasps.rotation_matrices, grasps.positions, grasps.widths / 2
    # The region's centre (x = -pad/2) and a radius that holds the widest region.
    centres = origin - (pad / 2) * R[:, :, 0]
    radius = float(np.sqrt((pad / 2) ** 2 + float(half_w.max()) ** 2 + half_z**2))
    # Candidates come per object, so grouping by object keeps each group's
    # neighbourhood (the points in its centres' bounding box + radius) small;
    # each group is then three (G, P_near) float32 GEMMs and one mask, as in
    # service.pipeline.sampling (a KD-tree ball query per grasp was 3x slower here).
    rows_all, local_all = [], []
    object_ids = grasps.object_ids
    for object_id in np.unique(object_ids):
        group = np.flatnonzero(object_ids == object_id)
        for chunk in _chunks(group, centres, points, radius):
            rows, local = _inside(points, chunk[0], chunk[1], R, origin, half_w, pad, half_z)
            rows_all.append(rows)
            local_all.append(local)
    rows = np.concatenate(rows_all)
    local = np.concatenate(local_all)
    if len(rows) > 1 and (np.diff(rows) < 0).any():  # groups interleave grasp indices
        order = np.argsort(rows, kind="stable")
        rows, local = rows[order], local[order]
    counts = np.bincount(rows, minlength=n).astype(np.int64)
    has = counts > 0
    if not has.any():
        return crops, counts
    starts = np.concatenate([[0], np.cumsum(counts)[:-1]])[has][:, None]
    c = counts[has][:, None]
    j = np.arange(num_points)[None, :]
    source = j % c  # 0 < n < N: cyclic repeat
    thin = c[:, 0] >= num_points
    if thin.any():  # n >= N: every (n/N)-th point
        source[thin] = (j * c[thin]) // num_points
    local *= np.float32(1.0 / scale)
    picked = np.take(local, starts + source, axis=0)  # (has, num_points, 3); 3x faster than local[index]
    if has.all():
        return picked, counts
    crops[has] = picked
    return crops, counts


_CHUNK_ENTRIES = 262_144  # (grasp, point) pairs per GEMM block: the temporaries stay in cache


def _chunks(group: np.ndarray, centres: np.ndarray, points: np.ndarray, radius: float):
    """(grasp indices, indices of the points near them) blocks for one object's grasps."""
    lo, hi = centres[group].min(axis=0) - radius, centres[group].max(axis=0) + radius
    near = np.flatnonzero(in_box(points, lo, hi))
    step = max(1, _CHUNK_ENTRIES // max(len(near), 1))
    for start in range(0, len(group), step):
        yield group[start : start + step], near


def _inside(
    points: np.ndarray,
    grasp_rows: np.ndarray,
    near: np.ndarray,
    R: np.ndarray,
    origin: np.ndarray,
    half_w: np.ndarray,
    pad: float,
    half_z: float,
) -> tuple[np.ndarray, np.ndarray]:
    """(grasp row, local xyz float32) of every near point inside a grasp's region,
    grouped by grasp and in scene order within a grasp."""
    if len(near) == 0:
        return np.zeros(0, dtype=np.int64), np.zeros((0, 3), dtype=np.float32)
    # Relative to the scene's first point (the same whatever the batch holds), so
    # float32 keeps ~0.1 um at any workspace offset.
    reference = points[0]
    pts_t = np.ascontiguousarray(
        (points[near] - reference).T, dtype=np.float32
    )  # (3, P): BLAS is ~10x slower on a transposed view
    axes = R[grasp_rows].astype(np.float32)  # (G, 3, 3), columns x, y, z
    o = (origin[grasp_rows] - reference).astype(np.float32)
    lx = axes[:, :, 0] @ pts_t - (o * axes[:, :, 0]).sum(axis=1, keepdims=True)
    mask = (lx >= -pad) & (lx <= 0.0)
    ly = axes[:, :, 1] @ pts_t - (o * axes[:, :, 1]).sum(axis=1, keepdims=True)
    mask &= np.abs(ly) <= half_w[grasp_rows].astype(np.float32)[:, None]
    lz = axes[:, :, 2] @ pts_t - (o * axes[:, :, 2]).sum(axis=1, keepdims=True)
    mask &= np.abs(lz) <= half_z
    flat = np.flatnonzero(mask)  # row-major: by grasp, then scene order
    local = np.stack([np.take(lx, flat), np.take(ly, flat), np.take(lz, flat)], axis=1)
    return grasp_rows[flat // len(near)], local


class QualityModel(Protocol):
    """What ``predict_quality`` needs of ``service.runtime.onnx_model.OnnxModel``."""

    card: dict[str, Any]

    def run(self, inputs: dict[str, np.ndarray]) -> np.ndarray: ...


def input_name(model: QualityModel) -> str:
    """The network's one input (the card's first; "points" by the interface note)."""
    inputs = model.card.get("inputs") or {"points": None}
    return next(iter(inputs))


def predict_quality(model: QualityModel, crops: np.ndarray, batch: int = 1024) -> np.ndarray:
    """(B, LEARNED_CLASSES) class probabilities (columns = classes 1..5) for (B, N, 3) crops,
    in chunks of ``batch`` rows (one onnxruntime call for a plan's ~1000 candidates)."""
    crops = np.ascontiguousarray(crops, dtype=np.float32)
    if len(crops) == 0:
        return np.zeros((0, LEARNED_CLASSES), dtype=np.float32)
    name = input_name(model)
    parts = [np.asarray(model.run({name: crops[i : i + batch]}), dtype=np.float32) for i in range(0, len(crops), batch)]
    probabilities = np.concatenate(parts, axis=0)
    if probabilities.shape != (len(crops), LEARNED_CLASSES):
        raise ValueError(
            f"grasp-quality model returned shape {probabilities.shape}, expected ({len(crops)}, {LEARNED_CLASSES})"
        )
    return probabilities


def expected_quality(probabilities: np.ndarray) -> np.ndarray:
    """E[class] mapped to [0, 1]: (E[class] - 1) / 4 (class 1 -> 0, class 5 -> 1)."""
    classes = np.arange(1, LEARNED_CLASSES + 1, dtype=np.float64)
    return (np.asarray(probabilities, dtype=np.float64) @ classes - 1.0) / (LEARNED_CLASSES - 1)


__all__ = [
    "CROP",
    "CropParams",
    "QualityModel",
    "closing_region_points",
    "expected_quality",
    "input_name",
    "predict_quality",
]
