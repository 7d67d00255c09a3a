"""Stage 4: force closure, GraphGrasp metrics, NMS, ranking (WORK IN PROGRESS)."""

from __future__ import annotations

from service.grasp import GraspBatch
from service.gripper import GripperGeometry
from service.objects import ObjectCloud
from service.params import ScoreParams


def score_grasps(candidates: GraspBatch, objects: list[ObjectCloud], gripper: GripperGeometry, params: ScoreParams) -> GraspBatch:
    return candidates
