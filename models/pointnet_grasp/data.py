"""Loading the grasp-quality dataset (.npz written by ``models.pointnet_grasp.dataset``).

The contract: ``points`` (M, N, 3) float32 closing-region crops in the gripper
frame (normalised), ``label`` (M,) int64 in 1..5, ``hard_negative`` (M,) bool,
``analytic_class`` (M,) int64 0..5, ``object_index`` (M,), ``object_names`` (K,),
``object_split`` (K,) "train" / "test" (4:1 by object), ``meta`` JSON.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from models.pointnet_grasp.metrics import CLASSES

REQUIRED = ("points", "label", "hard_negative", "analytic_class", "object_index", "object_names", "object_split")


@dataclass(frozen=True)
class GraspQualityData:
    """The arrays of one .npz; ``train`` / ``test`` are sample indices by the dataset's object split."""

    points: np.ndarray  # (M, N, 3) float32
    label: np.ndarray  # (M,) int64, classes 1..5
    hard_negative: np.ndarray  # (M,) bool
    analytic_class: np.ndarray  # (M,) int64, 0..5 (0 = not force closure)
    object_index: np.ndarray  # (M,) int64
    object_names: np.ndarray  # (K,) str
    object_split: np.ndarray  # (K,) "train" | "test"
    meta: dict[str, Any]
    source: str  # file path and sha256, for the model card
    train: np.ndarray
    test: np.ndarray

    @property
    def num_points(self) -> int:
        return int(self.points.shape[1])

    def summary(self) -> dict[str, Any]:
        """Counts for the logs and the model card: objects, samples, class balance per split."""

        def part(rows: np.ndarray) -> dict[str, Any]:
            objects = np.unique(self.object_index[rows])
            return {
                "samples": len(rows),
                "objects": [str(self.object_names[i]) for i in objects],
                "class_counts": {str(c): int((self.label[rows] == c).sum()) for c in CLASSES},
                "hard_negatives": int(self.hard_negative[rows].sum()),
            }

        return {
            "file": self.source,
            "points_per_sample": self.num_points,
            "train": part(self.train),
            "test": part(self.test),
            "meta": self.meta,
        }


def file_digest(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for chunk in iter(lambda: f.read(1 << 20), b""):
            h.update(chunk)
    return h.hexdigest()


def load_dataset(path: Path) -> GraspQualityData:
    """Read and check one dataset file; raises ValueError naming the field that is off."""
    path = Path(path)
    with np.load(path, allow_pickle=False) as z:
        missing = [k for k in REQUIRED if k not in z.files]
        if missing:
            raise ValueError(f"{path}: missing arrays {missing}")
        arrays = {k: z[k] for k in REQUIRED}
        meta = json.loads(str(z["meta"])) if "meta" in z.files else {}
    points = arrays["points"].astype(np.float32, copy=False)
    label = arrays["label"].astype(np.int64)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"{path}: points must be (M, N, 3), not {points.shape}")
    if len(label) and (label.min() < CLASSES[0] or label.max() > CLASSES[-1]):
        raise ValueError(f"{path}: label must be in {CLASSES[0]}..{CLASSES[-1]}")
    object_index = arrays["object_index"].astype(np.int64)
    split = np.asarray(arrays["object_split"]).astype(str)
    in_train = split[object_index] == "train"
    in_test = split[object_index] == "test"
    return GraspQualityData(
        points=points,
        label=label,
        hard_negative=arrays["hard_negative"].astype(bool),
        analytic_class=arrays["analytic_class"].astype(np.int64),
        object_index=object_index,
        object_names=np.asarray(arrays["object_names"]).astype(str),
        object_split=split,
        meta=meta,
        source=f"{path} (sha256 {file_digest(path)[:16]})",
        train=np.flatnonzero(in_train),
        test=np.flatnonzero(in_test),
    )
