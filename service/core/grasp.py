"""Grasps: one small immutable ``Grasp`` and the array-backed ``GraspBatch``.

A batch is one (N, GRASP_COLUMNS) float64 array; the column layout below is the
only place the numbers appear, and the properties are views of it (as
graspnetAPI's ``GraspGroup``). Poses are the grasp frame in the cloud's frame:
x = approach, y = closing direction, z = x × y, origin at the centre between the
fingertips (see ``service.core.gripper``).
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import overload

import numpy as np
from scipy.spatial.transform import Rotation

from service.core.params import METRIC_NAMES

# The PointNet grasp-quality paper's five quality classes, 1 (worst) .. 5 (best): the
# analytic quality class, the learned network's output width and the dataset's labels
# all count them with this one constant.
LEARNED_CLASSES = 5

# name -> (first column, width)
COLUMNS: dict[str, tuple[int, int]] = {
    "score": (0, 1),
    "width": (1, 1),  # finger opening, m
    "depth": (2, 1),  # contacts' distance behind the fingertips, m
    "rotation": (3, 9),  # row-major 3x3, columns = approach, closing, z axes
    "position": (12, 3),  # m
    "object_id": (15, 1),
    "mu_min": (16, 1),  # smallest grid friction at which the grasp is force closure
    "quality_class": (17, 1),  # 1 (worst) .. 5 (best); 0 = not force closure on the grid
    "metrics": (18, len(METRIC_NAMES)),  # per-metric scores in [0, 1], order METRIC_NAMES
    "contacts": (23, 6),  # the two contact points (m), finger -y then finger +y
    # The learned grasp-quality network's output (service.pipeline.learned_quality); zeros when
    # it did not score the grasp.
    "learned_class": (29, 1),  # argmax class 1 (worst) .. 5 (best); 0 = not scored
    "class_probabilities": (30, LEARNED_CLASSES),  # P(class 1) .. P(class 5)
    # The success calibration's probability that executing the grasp succeeds (service.runtime.success);
    # 0 when no calibration applied to the plan. Float32 values.
    "p_success": (35, 1),
}
GRASP_COLUMNS = 36


def _column(name: str) -> slice:
    start, width = COLUMNS[name]
    return slice(start, start + width)


@dataclass(frozen=True)
class Grasp:
    position: np.ndarray
    rotation: np.ndarray
    width: float
    depth: float
    score: float
    quality_class: int
    mu_min: float
    metrics: dict[str, float]
    object_id: int
    learned_class: int = 0
    class_probabilities: tuple[float, ...] = ()
    p_success: float = 0.0

    @property
    def approach(self) -> np.ndarray:
        return self.rotation[:, 0]

    @property
    def closing(self) -> np.ndarray:
        return self.rotation[:, 1]

    @property
    def quat_xyzw(self) -> np.ndarray:
        return Rotation.from_matrix(self.rotation).as_quat()


class GraspBatch:
    """N grasps in one array; whole-batch operations return new batches (no mutation)."""

    def __init__(self, array: np.ndarray | None = None) -> None:
        array = np.zeros((0, GRASP_COLUMNS)) if array is None else np.asarray(array, dtype=np.float64)
        if array.ndim != 2 or array.shape[1] != GRASP_COLUMNS:
            raise ValueError(f"grasp array must be (N, {GRASP_COLUMNS}), got {array.shape}")
        self.array = array

    @classmethod
    def from_parts(
        cls,
        *,
        positions: np.ndarray,
        rotations: np.ndarray,
        widths: np.ndarray,
        depths: np.ndarray,
        object_ids: np.ndarray,
        contacts: np.ndarray,
    ) -> GraspBatch:
        n = len(positions)
        array = np.zeros((n, GRASP_COLUMNS))
        array[:, _column("position")] = positions
        array[:, _column("rotation")] = np.asarray(rotations).reshape(n, 9)
        array[:, _column("width")] = np.asarray(widths).reshape(n, 1)
        array[:, _column("depth")] = np.asarray(depths).reshape(n, 1)
        array[:, _column("object_id")] = np.asarray(object_ids).reshape(n, 1)
        array[:, _column("contacts")] = np.asarray(contacts).reshape(n, 6)
        return cls(array)

    @classmethod
    def concatenate(cls, batches: list[GraspBatch]) -> GraspBatch:
        if not batches:
            return cls()
        return cls(np.concatenate([b.array for b in batches], axis=0))

    def __len__(self) -> int:
        return self.array.shape[0]

    @overload
    def __getitem__(self, index: int | np.integer) -> Grasp: ...

    @overload
    def __getitem__(self, index: slice | np.ndarray | list[int]) -> GraspBatch: ...

    def __getitem__(self, index: int | np.integer | slice | np.ndarray | list[int]) -> Grasp | GraspBatch:
        if isinstance(index, (int, np.integer)):
            row = self.array[index]
            return Grasp(
                position=row[_column("position")].copy(),
                rotation=row[_column("rotation")].reshape(3, 3).copy(),
                width=float(row[COLUMNS["width"][0]]),
                depth=float(row[COLUMNS["depth"][0]]),
                score=float(row[COLUMNS["score"][0]]),
                quality_class=int(row[COLUMNS["quality_class"][0]]),
                mu_min=float(row[COLUMNS["mu_min"][0]]),
                metrics=dict(zip(METRIC_NAMES, row[_column("metrics")].tolist())),
                object_id=int(row[COLUMNS["object_id"][0]]),
                learned_class=int(row[COLUMNS["learned_class"][0]]),
                class_probabilities=tuple(row[_column("class_probabilities")].tolist()),
                p_success=float(row[COLUMNS["p_success"][0]]),
            )
        return GraspBatch(self.array[index])

    def __iter__(self):
        for i in range(len(self)):
            yield self[i]

    # Column views ---------------------------------------------------------------
    def _scalar(self, name: str) -> np.ndarray:
        return self.array[:, COLUMNS[name][0]]

    @property
    def scores(self) -> np.ndarray:
        return self._scalar("score")

    @property
    def widths(self) -> np.ndarray:
        return self._scalar("width")

    @property
    def depths(self) -> np.ndarray:
        return self._scalar("depth")

    @property
    def object_ids(self) -> np.ndarray:
        return self._scalar("object_id").astype(np.int64)

    @property
    def mu_min(self) -> np.ndarray:
        return self._scalar("mu_min")

    @property
    def quality_classes(self) -> np.ndarray:
        return self._scalar("quality_class").astype(np.int64)

    @property
    def positions(self) -> np.ndarray:
        return self.array[:, _column("position")]

    @property
    def rotation_matrices(self) -> np.ndarray:
        return self.array[:, _column("rotation")].reshape(-1, 3, 3)

    @property
    def approaches(self) -> np.ndarray:
        return self.rotation_matrices[:, :, 0]

    @property
    def closings(self) -> np.ndarray:
        return self.rotation_matrices[:, :, 1]

    @property
    def metrics(self) -> np.ndarray:
        return self.array[:, _column("metrics")]

    @property
    def contacts(self) -> np.ndarray:
        return self.array[:, _column("contacts")].reshape(-1, 2, 3)

    @property
    def learned_classes(self) -> np.ndarray:
        return self._scalar("learned_class").astype(np.int64)

    @property
    def class_probabilities(self) -> np.ndarray:
        return self.array[:, _column("class_probabilities")]

    @property
    def p_success(self) -> np.ndarray:
        return self._scalar("p_success")

    @property
    def quats_xyzw(self) -> np.ndarray:
        if len(self) == 0:
            return np.zeros((0, 4))
        return Rotation.from_matrix(self.rotation_matrices).as_quat()

    # Whole-batch operations -----------------------------------------------------
    def with_scores(
        self, *, scores: np.ndarray, mu_min: np.ndarray, quality_classes: np.ndarray, metrics: np.ndarray
    ) -> GraspBatch:
        array = self.array.copy()
        array[:, COLUMNS["score"][0]] = scores
        array[:, COLUMNS["mu_min"][0]] = mu_min
        array[:, COLUMNS["quality_class"][0]] = quality_classes
        array[:, _column("metrics")] = metrics
        return GraspBatch(array)

    def with_learned(self, probabilities: np.ndarray) -> GraspBatch:
        """Attach the learned classifier's (N, 5) class probabilities and their argmax class."""
        probabilities = np.asarray(probabilities, dtype=np.float64).reshape(len(self), LEARNED_CLASSES)
        array = self.array.copy()
        array[:, _column("class_probabilities")] = probabilities
        array[:, COLUMNS["learned_class"][0]] = probabilities.argmax(axis=1) + 1 if len(self) else 0
        return GraspBatch(array)

    def with_p_success(self, p_success: np.ndarray) -> GraspBatch:
        """Attach each grasp's calibrated success probability, (N,) in [0, 1]."""
        array = self.array.copy()
        array[:, COLUMNS["p_success"][0]] = np.asarray(p_success, dtype=np.float32).reshape(len(self))
        return GraspBatch(array)

    def sort_by_score(self) -> GraspBatch:
        # Stable, so equal scores keep their sampling order (deterministic output).
        return GraspBatch(self.array[np.argsort(-self.scores, kind="stable")])

    def sort_by_p_success(self) -> GraspBatch:
        # Stable, so equal p_success (a flat stretch of the calibration) keeps the order it had.
        return GraspBatch(self.array[np.argsort(-self.p_success, kind="stable")])

    def transformed(self, rotation: np.ndarray, translation: np.ndarray) -> GraspBatch:
        """Express the batch in another frame: p' = R p + t for poses and contacts."""
        array = self.array.copy()
        array[:, _column("position")] = self.positions @ rotation.T + translation
        array[:, _column("rotation")] = np.einsum("ij,njk->nik", rotation, self.rotation_matrices).reshape(-1, 9)
        array[:, _column("contacts")] = (self.contacts @ rotation.T + translation).reshape(-1, 6)
        return GraspBatch(array)
