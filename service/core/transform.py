"""One rigid-transform type used from the wire conversion to the simulator.

Poses are named by their frames, ``T_to_from``: ``T_base_camera`` maps points in
the camera frame to the base frame, and ``T_a_c = T_a_b * T_b_c`` reads by eye.
Quaternions are (x, y, z, w), scipy's convention.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial.transform import Rotation


@dataclass(frozen=True, init=False)
class Transform:
    rotation: Rotation
    translation: np.ndarray  # (3,) float64, m

    def __init__(self, rotation: Rotation | None = None, translation: ArrayLike = (0.0, 0.0, 0.0)) -> None:
        # Any (x, y, z) sequence is accepted; the stored translation is always a (3,) float64 array.
        object.__setattr__(self, "rotation", Rotation.identity() if rotation is None else rotation)
        object.__setattr__(self, "translation", np.asarray(translation, dtype=np.float64).reshape(3))

    @classmethod
    def identity(cls) -> Transform:
        return cls()

    @classmethod
    def from_matrix(cls, matrix: ArrayLike) -> Transform:
        matrix = np.asarray(matrix, dtype=np.float64)
        return cls(Rotation.from_matrix(matrix[:3, :3]), matrix[:3, 3])

    @classmethod
    def from_quat_xyzw(cls, quat_xyzw: ArrayLike, translation: ArrayLike) -> Transform:
        return cls(Rotation.from_quat(np.asarray(quat_xyzw, dtype=np.float64)), translation)

    def as_matrix(self) -> np.ndarray:
        matrix = np.eye(4)
        matrix[:3, :3] = self.rotation.as_matrix()
        matrix[:3, 3] = self.translation
        return matrix

    def quat_xyzw(self) -> np.ndarray:
        return self.rotation.as_quat()

    def inverse(self) -> Transform:
        rotation_inv = self.rotation.inv()
        return Transform(rotation_inv, -rotation_inv.apply(self.translation))

    def __mul__(self, other: Transform) -> Transform:
        return Transform(self.rotation * other.rotation, self.rotation.apply(other.translation) + self.translation)

    def apply(self, points: np.ndarray) -> np.ndarray:
        """Map (N, 3) points (or one (3,) point) from the right-hand frame to the left."""
        return self.rotation.apply(points) + self.translation

    def apply_vectors(self, vectors: np.ndarray) -> np.ndarray:
        """Rotate directions (normals, axes): no translation."""
        return self.rotation.apply(vectors)
