"""What ``plan()`` returns: plain frozen dataclasses, no wire types."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from service.grasp import GraspBatch


@dataclass(frozen=True)
class OrientedBox:
    """Oriented bounding box in the cloud's frame: ``rotation`` columns are the box axes,
    ``extent`` the full side lengths along them (m)."""

    center: np.ndarray
    rotation: np.ndarray
    extent: np.ndarray


@dataclass(frozen=True)
class SceneObject:
    id: int
    point_count: int
    centroid: np.ndarray  # cloud frame, m
    box: OrientedBox
    support_height: float  # height of the object's lowest point above the support plane, m (0 = on the table)
    top_height: float  # height of its highest point above the support plane, m


@dataclass(frozen=True)
class Plan:
    frame: str
    objects: tuple[SceneObject, ...]
    grasps: GraspBatch  # ranked, best first, in the cloud's frame
    support_plane: np.ndarray  # (a, b, c, d), a x + b y + c z + d = 0 in the cloud frame, normal pointing up
    timings_ms: dict[str, float]
    counts: dict[str, int]  # points and candidates kept at each stage
    versions: dict[str, str] = field(default_factory=dict)
