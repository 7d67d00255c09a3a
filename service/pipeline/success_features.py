"""What the executed-success model sees of a grasp: a few numbers per candidate.

The analytic test judges the contacts on the observed normals; what happens when
the gripper closes and lifts also depends on how the grasp meets the object and
the table. Executed trials show it plainly: in the summary of
``python -m models.pointnet_grasp.trials --families held_out --objects-per-family 40``
the analytic scorer's top grasp on the held-out blob family held in 97.9% of 95
trials when it came from above (approach . -z >= 0.9) and in 67.4% of 46 from the
side. So the success model
(``models/success_mlp``) reads the five analytic metrics together with the
pose relative to the table and the opening:

======================  =========================================================
feature                 what
======================  =========================================================
force_closure ..        the five ``GraspBatch.metrics`` columns (GraphGrasp's
collision_margin        S_F, S_f, S_s, S_g, S_c), each in [0, 1]
approach_down           approach . -z: 1 straight down, 0 horizontal
closing_tilt            abs(closing . z): 0 when the jaws close horizontally
width_ratio             finger opening / the gripper's max opening
height                  grasp centre above the table, m
object_top              the object's highest point above the table, m
below_top               object_top - height: how deep the fingers reach, m
======================  =========================================================

Everything is in the table frame (z up, table at z = 0), where the scoring stage
works. The trial generator stores the raw pieces (metrics, rotations, positions,
widths, object tops) and builds the features with ``features_from`` too, so
training and serving compute them with the same code.
"""

from __future__ import annotations

import numpy as np

from service.core.grasp import GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import METRIC_NAMES
from service.pipeline.objects import ObjectCloud
from service.runtime.onnx_model import OnnxModel

FEATURE_NAMES: tuple[str, ...] = (
    *METRIC_NAMES,
    "approach_down",
    "closing_tilt",
    "width_ratio",
    "height",
    "object_top",
    "below_top",
)


def features_from(
    metrics: np.ndarray,
    rotations: np.ndarray,
    positions: np.ndarray,
    widths: np.ndarray,
    object_tops: np.ndarray,
    max_width: float,
) -> np.ndarray:
    """(N, len(FEATURE_NAMES)) float32 from the raw pieces (table frame): ``metrics`` (N, 5),
    ``rotations`` (N, 3, 3) with columns approach, closing, z; ``positions`` (N, 3);
    ``widths`` (N,) m; ``object_tops`` (N,) m, the top of each grasp's object."""
    rotations = np.asarray(rotations, dtype=np.float64).reshape(-1, 3, 3)
    height = np.asarray(positions, dtype=np.float64).reshape(-1, 3)[:, 2]
    tops = np.asarray(object_tops, dtype=np.float64).reshape(-1)
    columns = [
        np.asarray(metrics, dtype=np.float64).reshape(-1, len(METRIC_NAMES)),
        -rotations[:, 2, 0:1],
        np.abs(rotations[:, 2, 1:2]),
        (np.asarray(widths, dtype=np.float64).reshape(-1) / max_width)[:, None],
        height[:, None],
        tops[:, None],
        (tops - height)[:, None],
    ]
    return np.concatenate(columns, axis=1).astype(np.float32)


def object_tops(batch: GraspBatch, objects: list[ObjectCloud]) -> np.ndarray:
    """(N,) the highest point (z, table frame) of each grasp's object."""
    top = {obj.id: float(obj.points[:, 2].max()) if len(obj.points) else 0.0 for obj in objects}
    return np.asarray([top[int(i)] for i in batch.object_ids], dtype=np.float64)


def grasp_features(batch: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry) -> np.ndarray:
    """The success model's input for every grasp of a scored batch (table frame)."""
    return features_from(
        batch.metrics,
        batch.rotation_matrices,
        batch.positions,
        batch.widths,
        object_tops(batch, objects),
        gripper.max_width,
    )


def predict_success(model: OnnxModel, features: np.ndarray) -> np.ndarray:
    """(N,) float32 p_success of the rows of ``features`` (the ``success_mlp`` network, one call)."""
    if len(features) == 0:
        return np.zeros(0, np.float32)
    out = model.run({"features": np.ascontiguousarray(features, dtype=np.float32)})
    return np.clip(np.asarray(out, dtype=np.float32).reshape(len(features)), 0.0, 1.0)


__all__ = ["FEATURE_NAMES", "features_from", "grasp_features", "object_tops", "predict_success"]
