"""Per-object clouds between stages, and their description for the response."""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numba
import numpy as np
from shapely.geometry import MultiPoint
from shapely.geometry.base import BaseGeometry

from service.core.arrays import column_bounds
from service.core.results import OrientedBox, SceneObject
from service.core.transform import Transform

# m: an object whose lowest point (hidden sides completed) is this far above the table
# rests on another object: the sampler's shallow retry and the success scorer's model for
# such objects go by it
RESTS_ON_OBJECT = 0.01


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
    def bottom(self) -> float:
        """Its lowest point's height above the table, m (0 with no points); on the completed
        cloud, about where it rests. Computed once: ``rests_on_object`` and the success
        features' ``above_bottom`` both read it."""
        return float(self.points[:, 2].min()) if len(self.points) else 0.0

    @cached_property
    def rests_on_object(self) -> bool:
        """Whether it rests on another object rather than the table (``RESTS_ON_OBJECT``;
        meaningful on the completed cloud, whose hidden sides reach down to its support).
        Computed once: the sampler's retry, the scorer and the plan's ``versions`` all ask."""
        return len(self.points) > 0 and self.bottom >= RESTS_ON_OBJECT

    @cached_property
    def rectangle(self) -> BaseGeometry:
        """``top_view_rectangle`` of the points, computed once: the relations, the
        response's box and the width decline all ask for it (0.4 ms each)."""
        return top_view_rectangle(self.points)

    @cached_property
    def box(self) -> OrientedBox:
        """``oriented_box`` of the points, computed once."""
        return oriented_box(self.points, self.rectangle if len(self.points) >= 3 else None)


def top_view_rectangle(points: np.ndarray) -> BaseGeometry:
    """Minimum-area rectangle of the points' xy (shapely; a Polygon, or a LineString /
    Point when they are collinear / one), computed on their convex hull."""
    xy = np.asarray(points, dtype=np.float64)[:, :2]
    if len(xy) >= 3:
        # The rectangle only depends on the hull (shapely takes the hull of what it is
        # given first), and shapely is slow on every point; Qhull's set-up costs more than
        # this compiled monotone chain on an object's few hundred points.
        hull = hull_vertices(xy)
        if len(hull) >= 3:  # else collinear: use them all
            xy = xy[hull]
    return MultiPoint(xy).minimum_rotated_rectangle


def hull_vertices(xy: np.ndarray) -> np.ndarray:
    """Indices of the 2-D convex hull's corners of (n, 2) ``xy``, counter-clockwise
    (Andrew's monotone chain; points on an edge are not corners); empty when they are
    collinear."""
    xy = np.ascontiguousarray(xy, dtype=np.float64)
    return _monotone_chain(xy, np.lexsort((xy[:, 1], xy[:, 0])))


@numba.njit(cache=True, nogil=True)
def _monotone_chain(xy: np.ndarray, order: np.ndarray) -> np.ndarray:
    # ``order``: the points by x, then y
    n = xy.shape[0]
    hull = np.empty(2 * n + 1, dtype=np.int64)
    k = 0
    for sweep in range(2):  # the lower chain left to right, then the upper right to left
        floor = k
        for m in range(n):
            i = order[m] if sweep == 0 else order[n - 1 - m]
            while k >= floor + 2:
                a, b = hull[k - 2], hull[k - 1]
                cross = (xy[b, 0] - xy[a, 0]) * (xy[i, 1] - xy[a, 1]) - (xy[b, 1] - xy[a, 1]) * (xy[i, 0] - xy[a, 0])
                if cross > 0.0:
                    break
                k -= 1
            hull[k] = i
            k += 1
        k -= 1  # each chain's last point starts the other
    return hull[:k] if k >= 3 else hull[:0]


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
