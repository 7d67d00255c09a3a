"""Hidden-side completion for single-view clouds of objects on a support.

From one viewpoint no convex object shows two opposite faces, so a purely
observed cloud has almost no antipodal point pairs. Objects rest on something,
and the camera sees them from above, so we infer the hidden side walls the way
a height map does: take the object's top-view footprint (convex hull of its
points projected on the table), and fill vertical walls along the footprint's
boundary from the object's bottom up to the observed top near that boundary.
Wall normals are the outward 2-D hull normals. Walls are only added where no
observed point is already within ``spacing``, so visible sides stay as seen.

This is exact for upright prisms (boxes, cylinders) and a conservative outer
bound (the visual hull) for spheres and tapering shapes. Inferred points are
flagged so a caller can tell them from measurements.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from scipy.spatial import ConvexHull, QhullError, cKDTree

from service.objects import ObjectCloud


@dataclass(frozen=True)
class CompletedObject:
    cloud: ObjectCloud  # observed + inferred points, table frame
    inferred: np.ndarray  # (N,) bool: True for inferred wall points


def complete_hidden_sides(obj: ObjectCloud, spacing: float, table_contact_height: float = 0.02) -> CompletedObject:
    """Add inferred wall points to ``obj``.

    ``table_contact_height``: an object whose lowest observed point is below this
    height is taken to stand on the table (z = 0); otherwise on whatever is under
    its lowest observed point (a stacked object).
    """
    observed = obj.points
    none_inferred = CompletedObject(obj, np.zeros(len(observed), dtype=bool))
    if len(observed) < 4 or spacing <= 0:
        return none_inferred
    xy = observed[:, :2]
    try:
        hull = ConvexHull(xy)
    except QhullError:
        return none_inferred
    corners = xy[hull.vertices]  # counter-clockwise for 2-D input
    edges = np.roll(corners, -1, axis=0) - corners
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 1e-9
    corners, edges, lengths = corners[keep], edges[keep], lengths[keep]
    if len(corners) < 3:
        return none_inferred

    # Boundary samples every `spacing` along each hull edge, with the edge's outward normal.
    per_edge = np.maximum(1, np.ceil(lengths / spacing).astype(int))
    edge_index = np.repeat(np.arange(len(corners)), per_edge)
    fraction = np.concatenate([np.arange(n) / n for n in per_edge])
    boundary = corners[edge_index] + fraction[:, None] * edges[edge_index]
    outward = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]
    boundary_normals = outward[edge_index]

    # The wall's top at each boundary sample: the highest observed point nearby.
    xy_tree = cKDTree(xy)
    near = xy_tree.query_ball_point(boundary, r=2.5 * spacing)
    top = np.array([observed[idx, 2].max() if idx else np.nan for idx in near])
    has_top = np.isfinite(top)
    boundary, boundary_normals, top = boundary[has_top], boundary_normals[has_top], top[has_top]
    bottom = observed[:, 2].min()
    if bottom < table_contact_height:
        bottom = 0.0

    steps = np.maximum(1, np.ceil((top - bottom) / spacing).astype(int))
    column = np.repeat(np.arange(len(boundary)), steps)
    level = np.concatenate([np.arange(n) for n in steps]) * spacing + bottom
    walls = np.column_stack([boundary[column], level])
    wall_normals = np.column_stack([boundary_normals[column], np.zeros(len(column))])

    distance, _ = cKDTree(observed).query(walls, k=1, distance_upper_bound=spacing)
    new = ~np.isfinite(distance)
    walls, wall_normals = walls[new], wall_normals[new]
    cloud = ObjectCloud(
        id=obj.id,
        points=np.vstack([observed, walls]),
        normals=np.vstack([obj.normals, wall_normals]),
    )
    inferred = np.concatenate([np.zeros(len(observed), dtype=bool), np.ones(len(walls), dtype=bool)])
    return CompletedObject(cloud, inferred)
