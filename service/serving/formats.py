"""Plan responses in other grasp formats: graspnetAPI's ``GraspGroup`` array.

graspnetAPI (graspnet/graspnetAPI, ``grasp.py``) keeps a batch of grasps as one
(N, 17) float array, one row per grasp::

    [score, width, height, depth, rotation (9, row-major 3x3), translation (3), object_id]

``GRASPNET_COLUMNS`` below is that layout, the one place its numbers appear. What
the columns mean is read off graspnetAPI's own drawing and collision code
(``utils.plot_gripper_pro_max``, ``utils.eval_utils.collision_detection``), in the
gripper frame given by ``rotation`` (its columns are the frame's axes):

- x (column 0) = approach, from the palm towards the object; y (column 1) = the
  width (closing) direction, the fingers' inner faces at y = -width/2 and +width/2;
  z (column 2) = x × y, the direction ``height`` is measured along.
- ``translation`` is the frame's origin: on the axis between the fingers, ``depth``
  *behind* the fingertips, which reach forward to x = +depth (the palm is behind
  the origin, at negative x).
- ``height``: the fingers' extent along z.
- ``score``: higher is better (``sort_by_score`` puts the highest first and ``nms``
  keeps it).

graspd's grasp frame (``proto/graspd/v1/graspd.proto``) has the same axes, so the
rotation copies over unchanged; its origin is the centre between the fingertips and
its ``depth`` is the contacts' distance behind them. So graspnet's translation is
graspd's position moved ``depth`` back along the approach::

    translation = position - depth * approach      position = translation + depth * approach

``height`` is the gripper's ``finger_breadth`` (the pad width along z), ``width``
is graspd's opening (both inner-face separations), ``score`` graspd's ``score`` and
``object_id`` graspd's ``SceneObject.id``. Rows keep graspd's ranking (by
``p_success`` when a success calibration applied), so ``sort_by_score`` may reorder
them. The array is float64, as current graspnetAPI's ``Grasp`` and ``GraspGroup``
hold theirs.

Both the REST transport (``format=graspnet``) and the client helper
(``client.formats``) convert the ``PlanResponse`` JSON (ProtoJSON with proto field
names, what ``plan_to_rest`` and the clients return), so the two arrays are equal
by construction. Pure numpy: the serving path imports no client code.
"""

from __future__ import annotations

import io
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from service.core.errors import InvalidArgument

# name -> (first column, width) of a graspnetAPI grasp row.
GRASPNET_COLUMNS: dict[str, tuple[int, int]] = {
    "score": (0, 1),
    "width": (1, 1),  # inner-face separation, m
    "height": (2, 1),  # the fingers' extent along z, m
    "depth": (3, 1),  # fingertips' distance in front of the translation, along x, m
    "rotation": (4, 9),  # row-major 3x3, columns = approach (x), width direction (y), z
    "translation": (13, 3),  # m, in the cloud's frame
    "object_id": (16, 1),
}
GRASPNET_ROW = 17

# Values of POST /v1/plan's ``format`` query parameter.
JSON_FORMAT = "json"
GRASPNET_FORMAT = "graspnet"
RESPONSE_FORMATS = (JSON_FORMAT, GRASPNET_FORMAT)
NPY_MEDIA_TYPE = "application/octet-stream"


def graspnet_column(array: np.ndarray, name: str) -> np.ndarray:
    """A view of column ``name`` of an (N, 17) graspnet array: (N,) for one-wide columns, else (N, width)."""
    start, width = GRASPNET_COLUMNS[name]
    return array[:, start] if width == 1 else array[:, start : start + width]


@dataclass(frozen=True)
class GraspPoses:
    """graspd grasps as arrays, in the cloud's frame (m): the part of a grasp graspnet's row carries.

    ``rotation`` (N, 3, 3) has columns approach, closing, z; ``position`` (N, 3) is the
    centre between the fingertips; ``depth`` the contacts' distance behind them.
    """

    rotation: np.ndarray
    position: np.ndarray
    width: np.ndarray
    depth: np.ndarray
    score: np.ndarray
    object_id: np.ndarray  # int64

    def __len__(self) -> int:
        return len(self.score)

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, :, 0]

    def first(self, count: int) -> GraspPoses:
        """The first ``count`` grasps (the best, in a plan's order)."""
        return GraspPoses(**{name: getattr(self, name)[:count] for name in self.__dataclass_fields__})

    @classmethod
    def from_response(cls, response: Mapping[str, Any]) -> GraspPoses:
        """The grasps of a ``PlanResponse`` dict (proto field names), in its order.

        ProtoJSON leaves out zero numbers unless asked to print them, so a missing
        number or vector component reads as 0; a rotation must have its nine values.
        """
        grasps: Sequence[Mapping[str, Any]] = response.get("grasps") or []
        rotations = np.zeros((len(grasps), 3, 3))
        for i, grasp in enumerate(grasps):
            values = grasp.get("rotation") or []
            if len(values) != 9:
                raise ValueError(f"grasps[{i}].rotation: expected 9 values (row-major 3x3), got {len(values)}")
            rotations[i] = np.asarray(values, dtype=np.float64).reshape(3, 3)
        return cls(
            rotation=rotations,
            position=np.array([vec3(g.get("position")) for g in grasps], dtype=np.float64).reshape(-1, 3),
            width=np.array([float(g.get("width", 0.0)) for g in grasps], dtype=np.float64),
            depth=np.array([float(g.get("depth", 0.0)) for g in grasps], dtype=np.float64),
            score=np.array([float(g.get("score", 0.0)) for g in grasps], dtype=np.float64),
            object_id=np.array([int(g.get("object_id", 0)) for g in grasps], dtype=np.int64),
        )


def vec3(value: Mapping[str, Any] | None) -> tuple[float, float, float]:
    """A ProtoJSON ``Vec3`` ({"x", "y", "z"}, zeros possibly left out) as a tuple."""
    value = value or {}
    return float(value.get("x", 0.0)), float(value.get("y", 0.0)), float(value.get("z", 0.0))


def to_graspnet(grasps: GraspPoses, height: float) -> np.ndarray:
    """graspd grasps -> the (N, 17) float64 graspnet array; ``height`` (m) is the finger breadth."""
    array = np.zeros((len(grasps), GRASPNET_ROW), dtype=np.float64)
    graspnet_column(array, "score")[:] = grasps.score
    graspnet_column(array, "width")[:] = grasps.width
    graspnet_column(array, "height")[:] = height
    graspnet_column(array, "depth")[:] = grasps.depth
    graspnet_column(array, "rotation")[:] = grasps.rotation.reshape(-1, 9)
    graspnet_column(array, "translation")[:] = grasps.position - grasps.depth[:, None] * grasps.approach
    graspnet_column(array, "object_id")[:] = grasps.object_id
    return array


def from_graspnet(array: np.ndarray) -> tuple[GraspPoses, np.ndarray]:
    """An (N, 17) graspnet array -> (graspd grasps, heights (N,)), the inverse of ``to_graspnet``."""
    array = np.asarray(array, dtype=np.float64)
    if array.ndim != 2 or array.shape[1] != GRASPNET_ROW:
        raise ValueError(f"graspnet array: expected shape (N, {GRASPNET_ROW}), got {array.shape}")
    rotation = graspnet_column(array, "rotation").reshape(-1, 3, 3).copy()
    depth = graspnet_column(array, "depth").copy()
    grasps = GraspPoses(
        rotation=rotation,
        position=graspnet_column(array, "translation") + depth[:, None] * rotation[:, :, 0],
        width=graspnet_column(array, "width").copy(),
        depth=depth,
        score=graspnet_column(array, "score").copy(),
        object_id=np.rint(graspnet_column(array, "object_id")).astype(np.int64),
    )
    return grasps, graspnet_column(array, "height").copy()


def graspnet_from_response(response: Mapping[str, Any], height: float) -> np.ndarray:
    """A ``PlanResponse`` dict -> its grasps as the (N, 17) graspnet array (``height`` = finger breadth, m)."""
    return to_graspnet(GraspPoses.from_response(response), height)


def npy_bytes(array: np.ndarray) -> bytes:
    """``array`` as the bytes of a ``.npy`` file (what ``numpy.load`` and ``GraspGroup().from_npy`` read)."""
    buffer = io.BytesIO()
    np.save(buffer, array, allow_pickle=False)
    return buffer.getvalue()


def response_format(value: str | None) -> str:
    """The ``format`` query parameter checked: unset means JSON."""
    if value is None or value == JSON_FORMAT:
        return JSON_FORMAT
    if value not in RESPONSE_FORMATS:
        raise InvalidArgument("format", f"unknown format {value!r}; known: {', '.join(RESPONSE_FORMATS)}")
    return value
