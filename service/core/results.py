"""What ``plan()`` returns: plain frozen dataclasses, no wire types."""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal

import numpy as np

from service.core.grasp import GraspBatch


@dataclass(frozen=True)
class OrientedBox:
    """Oriented bounding box in the cloud's frame: ``rotation`` columns are the box axes,
    ``extent`` the full side lengths along them (m)."""

    center: np.ndarray
    rotation: np.ndarray
    extent: np.ndarray


RelationKind = Literal["supports", "supported_by", "leans_on", "leaned_on_by"]


@dataclass(frozen=True)
class Relation:
    """One support relation, from the owning object's point of view (stacked-objects
    paper, Sec. 4.2): "supports" = this object holds ``other_id`` up (UD),
    "supported_by" (DU), "leans_on" = this object leans against ``other_id`` (LS),
    "leaned_on_by" (SL). No-relation pairs are not listed."""

    other_id: int
    kind: RelationKind
    probability: float


@dataclass(frozen=True)
class SecurityScore:
    """delta = psi + phi + omega (stacked-objects paper, Eq. 24-27)."""

    relation: float  # psi: discrete / top / bottom set
    shape: float  # phi: class score
    size: float  # omega: size score
    total: float  # delta


# Why an object gets no grasps (the names are graspd.v1's SceneObject.DeclineCode):
# WIDER_THAN_OPENING and BELOW_MIN_P_SUCCESS are declines (the service could offer a grasp
# and chooses not to: ``DeclineParams``); NO_CANDIDATE and OUT_OF_REACH are not: no grasp
# was found at all, or none inside the request's reach limit (``SampleParams``).
DeclineCode = Literal["NOT_DECLINED", "WIDER_THAN_OPENING", "BELOW_MIN_P_SUCCESS", "NO_CANDIDATE", "OUT_OF_REACH"]
DECLINES: tuple[DeclineCode, ...] = ("WIDER_THAN_OPENING", "BELOW_MIN_P_SUCCESS")


@dataclass(frozen=True)
class SceneObject:
    id: int
    point_count: int
    centroid: np.ndarray  # cloud frame, m
    box: OrientedBox
    support_height: float  # height of the object's lowest point above the support plane, m (0 = on the table)
    top_height: float  # height of its highest point above the support plane, m
    # Stages classify / relate / order (stacked-objects paper); defaults = stage not run.
    shape_class: str = "unknown"  # cube | cylinder | pyramid | other; "unknown" = no classifier loaded
    shape_confidence: float = 0.0  # probability of shape_class
    shape_probabilities: dict[str, float] = field(default_factory=dict)
    size_class: str = ""  # small | medium | large
    relations: tuple[Relation, ...] = ()
    order_set: str = ""  # discrete (Q_C) | top (Q_D) | bottom (Q_E)
    security: SecurityScore | None = None
    pick_order: int = -1  # 0 = pick first; -1 = not ordered
    # Stage decline: why the object gets no grasps, in words ("" = it was not declined and
    # grasps were found), and the same as a code a program can test.
    declined: str = ""
    decline_code: DeclineCode = "NOT_DECLINED"


# Suspicious input that did not stop the plan (graspd.v1's PlanWarning.Code names).
WarningCode = Literal[
    "CLOUD_SPAN_OVER_20M",
    "MEDIAN_DEPTH_OVER_5M",
    "NO_SUPPORT_PLANE",
    "FEW_POINTS_IN_WORKSPACE",
    "CAMERA_BELOW_TABLE",
    "ONLY_SMALL_SEGMENTS",
]


@dataclass(frozen=True)
class PlanWarning:
    code: WarningCode
    message: str  # one sentence, with the numbers


@dataclass(frozen=True)
class Plan:
    frame: str
    objects: tuple[SceneObject, ...]
    grasps: GraspBatch  # ranked, best first, in the cloud's frame
    support_plane: np.ndarray  # (a, b, c, d), a x + b y + c z + d = 0 in the cloud frame, normal pointing up
    timings_ms: dict[str, float]
    counts: dict[str, int]  # points and candidates kept at each stage
    versions: dict[str, str] = field(default_factory=dict)
    pick_order: tuple[int, ...] = ()  # object ids, first pick first
    warnings: tuple[PlanWarning, ...] = ()
    target_object_id: int | None = None  # the object the request's target selected
