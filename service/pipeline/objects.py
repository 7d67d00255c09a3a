"""Per-object clouds between stages, and their description for the response."""

from __future__ import annotations

import contextlib
from collections.abc import Callable, Iterable
from concurrent.futures import Executor
from dataclasses import dataclass
from functools import cached_property
from typing import TypeVar

import numpy as np
from scipy.spatial import ConvexHull, QhullError
from shapely.geometry import MultiPoint
from shapely.geometry.base import BaseGeometry

from service.core.arrays import column_bounds
from service.core.results import OrientedBox, SceneObject
from service.core.transform import Transform

_Item = TypeVar("_Item")
_Result = TypeVar("_Result")


@dataclass(frozen=True)
class ObjectCloud:
    """One segmented object, in the table frame (z up, table at z = 0)."""

    id: int
    points: np.ndarray  # (N, 3)
    normals: np.ndarray  # (N, 3) unit, outwards

    @property
    def centroid(self) -> np.ndarray:
        return self.points.mean(axis=0)

    @cached_property
    def rectangle(self) -> BaseGeometry:
        """``top_view_rectangle`` of the points, computed once: the relations, the
        response's box and the width decline all ask for it (0.4 ms each)."""
        return top_view_rectangle(self.points)

    @cached_property
    def box(self) -> OrientedBox:
        """``oriented_box`` of the points, computed once."""
        return oriented_box(self.points, self.rectangle if len(self.points) >= 3 else None)


def per_object(
    work: Callable[[_Item], _Result], items: Iterable[_Item], executor: Executor | None = None
) -> list[_Result]:
    """``work`` on each item, in order: on ``executor``'s threads when there is one
    (``plan(executor=...)``), else one after the other on this thread."""
    return list(executor.map(work, items) if executor is not None else map(work, items))


def top_view_rectangle(points: np.ndarray) -> BaseGeometry:
    """Minimum-area rectangle of the points' xy (shapely; a Polygon, or a LineString /
    Point when they are collinear / one), computed on their convex hull."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) >= 3:
        # the rectangle only depends on the hull; shapely is slow on every point
        with contextlib.suppress(QhullError):  # degenerate (collinear) points: use them all
            xy = xy[ConvexHull(xy).vertices]
    return MultiPoint(xy).minimum_rotated_rectangle


def oriented_box(points: np.ndarray, rectangle: BaseGeometry | None = None) -> OrientedBox:
    """Gravity-aligned box: yaw from the top-view minimum-area rectangle (shapely), z up;
    ``rectangle``: that rectangle, when already known.

    Objects rest on the table, so a box aligned with the table normal is what a
    robot wants (a free 3-D OBB tilts on partial, one-sided views).
    """
    x_axis = np.array([1.0, 0.0, 0.0])
    if len(points) >= 3:
        rectangle = top_view_rectangle(points) if rectangle is None else rectangle
        if rectangle.geom_type == "Polygon":
            corners = np.asarray(rectangle.exterior.coords)[:3]
            edges = np.diff(corners, axis=0)
            longest = edges[np.argmax(np.linalg.norm(edges, axis=1))]
            if np.linalg.norm(longest) > 1e-9:
                x_axis = np.array([longest[0], longest[1], 0.0]) / np.linalg.norm(longest)
    rotation = np.column_stack([x_axis, np.cross([0.0, 0.0, 1.0], x_axis), [0.0, 0.0, 1.0]])
    local = points @ rotation
    lo, hi = column_bounds(local)
    return OrientedBox(center=rotation @ ((lo + hi) / 2), rotation=rotation, extent=hi - lo)


def describe_objects(objects: list[ObjectCloud], T_cloud_table: Transform) -> tuple[SceneObject, ...]:
    described = []
    R = T_cloud_table.rotation.as_matrix()
    for obj in objects:
        box = obj.box
        described.append(
            SceneObject(
                id=obj.id,
                point_count=len(obj.points),
                centroid=T_cloud_table.apply(obj.centroid),
                box=OrientedBox(center=T_cloud_table.apply(box.center), rotation=R @ box.rotation, extent=box.extent),
                support_height=float(max(obj.points[:, 2].min(), 0.0)),
                top_height=float(obj.points[:, 2].max()),
            )
        )
    return tuple(described)
