"""Stage 3: antipodal grasp candidates (WORK IN PROGRESS)."""

from __future__ import annotations

import numpy as np

from service.grasp import GraspBatch
from service.gripper import GripperGeometry
from service.objects import ObjectCloud
from service.params import SampleParams


def sample_grasps(scene_points: np.ndarray, objects: list[ObjectCloud], gripper: GripperGeometry, params: SampleParams, rng: np.random.Generator) -> GraspBatch:
    return GraspBatch()
