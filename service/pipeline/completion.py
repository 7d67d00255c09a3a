"""Hidden-side completion for single-view clouds of objects on a support.

From one viewpoint no convex object shows two opposite faces, so a purely
observed cloud has almost no antipodal point pairs. Objects rest on something,
and the camera sees them from above, so we infer the hidden side walls the way
a height map does: take the object's top-view footprint (convex hull of its
points projected on the table), and fill vertical walls along the footprint's
boundary from the object's bottom up to the observed top near that boundary.
Wall normals are the outward 2-D hull normals. Walls are only added where no
observed point is already within ``spacing``, so visible sides stay as seen.

This is exact for upright prisms (boxes, cylinders) and an outer bound for
spheres and tapering shapes. How far from exact, against the simulated objects' meshes
(``graspd bench completion``, ``client/sim/README.md``): over 190 single views of ten
families, a median inferred normal is 21 deg off the true surface's and 35% of the
inferred points stand more than 3 mm outside it; 0.5 deg on boxes, 31-39 deg on the
blob, random-URDF, superquadric, convex-hull and tapered families (the held-out blobs
36.9), 17.5 on YCB, 35.5 deg on square pyramids and 53 on those resting on a base box.
When the camera position is known, wall points that the camera would have seen are
carved away: if the observed surface along the ray to a wall point lies behind it, the
ray passed through free space there
(space carving), so only the truly hidden walls remain. That is what keeps a
sphere's visible front as measured, with its real normals. Inferred points
are appended after the observed points, so a caller can tell them from measurements.
"""

from __future__ import annotations

import numba
import numpy as np
from scipy.spatial import ConvexHull, QhullError

from service.core.arrays import row_norms
from service.pipeline.objects import ObjectCloud


class FreeSpace:
    """Which points the camera saw through: an angular z-buffer of the observed
    scene (all points, table included) as seen from the camera position, in angular
    bins ~1.5 ``spacing`` wide at the scene's median range."""

    def __init__(self, scene_points: np.ndarray, camera_position: np.ndarray, spacing: float) -> None:
        self.camera = np.asarray(camera_position, dtype=np.float64)
        rays = scene_points - self.camera
        scene_ranges = row_norms(rays)
        self.bin_rad = 1.5 * spacing / max(float(np.median(scene_ranges)), 0.1)
        keys = self._bins(rays, scene_ranges)
        # The nearest range per bin: sorted by bin, the minimum over each run.
        order = np.argsort(keys)
        keys = keys[order]
        first = np.flatnonzero(np.r_[True, keys[1:] != keys[:-1]])
        self.keys, self.nearest = keys[first], np.minimum.reduceat(scene_ranges[order], first)

    def _bins(self, rays: np.ndarray, ranges: np.ndarray) -> np.ndarray:
        # The angular bin of each ray (points less the camera position; ``ranges``: their lengths).
        azimuth = np.arctan2(rays[:, 1], rays[:, 0])
        elevation = np.arcsin(np.clip(rays[:, 2] / np.maximum(ranges, 1e-12), -1.0, 1.0))
        a = np.floor((azimuth + np.pi) / self.bin_rad).astype(np.int64)
        e = np.floor((elevation + np.pi / 2) / self.bin_rad).astype(np.int64)
        return a * 100_000 + e

    def seen_through(self, points: np.ndarray, tolerance: float) -> np.ndarray:
        """True where the observed surface on the ray lies more than ``tolerance`` behind the point."""
        rays = points - self.camera
        ranges = row_norms(rays)
        keys = self._bins(rays, ranges)
        where = np.searchsorted(self.keys, keys)
        where = np.minimum(where, len(self.keys) - 1)
        known = self.keys[where] == keys
        return known & (self.nearest[where] > ranges + tolerance)


def _counts_up(counts: np.ndarray) -> np.ndarray:
    """0, 1, ..., n - 1 for each n of ``counts``, concatenated (int64)."""
    starts = np.cumsum(counts) - counts
    return np.arange(int(counts.sum()), dtype=np.int64) - np.repeat(starts, counts)


@numba.njit(cache=True, nogil=True)
def _highest_within(query: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) the largest z of the (N, 3) ``points`` (sorted by x) whose xy lies within
    ``radius`` of each (Q, 2) ``query`` point, NaN where none does."""
    out = np.full(query.shape[0], np.nan)
    radius_sq = radius * radius
    xs = points[:, 0]
    for q in range(query.shape[0]):
        best = -np.inf
        start, stop = _x_window(xs, query[q, 0], radius)
        for p in range(start, stop):
            dx, dy = points[p, 0] - query[q, 0], points[p, 1] - query[q, 1]
            if dx * dx + dy * dy <= radius_sq and points[p, 2] > best:
                best = points[p, 2]
        if best > -np.inf:
            out[q] = best
    return out


@numba.njit(cache=True, nogil=True)
def _any_closer(query: np.ndarray, points: np.ndarray, radius: float) -> np.ndarray:
    """(Q,) whether any of the (N, 3) ``points`` (sorted by x) lies closer than ``radius``
    to each (Q, 3) ``query`` point: a k-d tree's nearest-neighbour query with that upper
    bound finds one (its squared distance, summed x, y, z in that order, below the
    bound's square)."""
    out = np.zeros(query.shape[0], dtype=np.bool_)
    radius_sq = radius * radius
    xs = points[:, 0]
    for q in range(query.shape[0]):
        start, stop = _x_window(xs, query[q, 0], radius)
        for p in range(start, stop):
            dx, dy, dz = query[q, 0] - points[p, 0], query[q, 1] - points[p, 1], query[q, 2] - points[p, 2]
            if dx * dx + dy * dy + dz * dz < radius_sq:
                out[q] = True
                break
    return out


@numba.njit(cache=True, nogil=True, inline="always")
def _x_window(xs: np.ndarray, x: float, radius: float) -> tuple[int, int]:
    # The run of the sorted ``xs`` within ``radius`` of ``x``, a little wider than that so
    # that rounding in x +- radius drops no point; the callers' own tests decide. Objects
    # are some centimetres across and the radius millimetres, so a query looks at a few
    # points of the hundreds (a direct loop over all of them, or a k-d tree's set-up and
    # calls, cost more).
    reach = radius * (1.0 + 1e-9)
    return int(np.searchsorted(xs, x - reach, side="left")), int(np.searchsorted(xs, x + reach, side="right"))


def complete_hidden_sides(
    obj: ObjectCloud,
    spacing: float,
    free_space: FreeSpace | None = None,
    table_contact_height: float = 0.02,
) -> ObjectCloud:
    """``obj`` with inferred wall points appended after its observed ones (so
    ``points[len(obj.points):]`` are the inferred ones), carved by ``free_space``.

    ``table_contact_height``: an object whose lowest observed point is below this
    height is taken to stand on the table (z = 0); otherwise on whatever is under
    its lowest observed point (a stacked object).
    """
    observed = obj.points
    if len(observed) < 4 or spacing <= 0:
        return obj
    xy = observed[:, :2]
    try:
        hull = ConvexHull(xy)
    except QhullError:
        return obj
    corners = xy[hull.vertices]  # counter-clockwise for 2-D input
    edges = np.roll(corners, -1, axis=0) - corners
    lengths = np.linalg.norm(edges, axis=1)
    keep = lengths > 1e-9
    corners, edges, lengths = corners[keep], edges[keep], lengths[keep]
    if len(corners) < 3:
        return obj

    # Boundary samples every `spacing` along each hull edge, with the edge's outward normal.
    per_edge = np.maximum(1, np.ceil(lengths / spacing).astype(int))
    edge_index = np.repeat(np.arange(len(corners)), per_edge)
    fraction = _counts_up(per_edge) / per_edge[edge_index]  # 0, 1/n, ..., (n-1)/n on each edge
    boundary = corners[edge_index] + fraction[:, None] * edges[edge_index]
    outward = np.column_stack([edges[:, 1], -edges[:, 0]]) / lengths[:, None]
    boundary_normals = outward[edge_index]

    # The wall's top at each boundary sample: the highest observed point nearby.
    by_x = np.ascontiguousarray(observed[np.argsort(observed[:, 0], kind="stable")], dtype=np.float64)
    top = _highest_within(np.ascontiguousarray(boundary), by_x, 2.5 * spacing)
    has_top = np.isfinite(top)
    boundary, boundary_normals, top = boundary[has_top], boundary_normals[has_top], top[has_top]
    bottom = observed[:, 2].min()
    if bottom < table_contact_height:
        bottom = 0.0

    steps = np.maximum(1, np.ceil((top - bottom) / spacing).astype(int))
    column = np.repeat(np.arange(len(boundary)), steps)
    level = _counts_up(steps) * spacing + bottom
    walls = np.column_stack([boundary[column], level])
    wall_normals = np.column_stack([boundary_normals[column], np.zeros(len(column))])

    new = ~_any_closer(walls, by_x, spacing)
    if free_space is not None:
        new &= ~free_space.seen_through(walls, tolerance=2 * spacing)
    walls, wall_normals = walls[new], wall_normals[new]
    return ObjectCloud(id=obj.id, points=np.vstack([observed, walls]), normals=np.vstack([obj.normals, wall_normals]))


COMPLETION_MIN_SPACING = 0.003  # m: finer inferred walls add points, not grasps


def scene_completion(
    scene_points: np.ndarray, camera_position: np.ndarray | None, voxel_size: float
) -> tuple[float, FreeSpace | None]:
    """What ``complete_hidden_sides`` takes besides the object, the same for every object of
    a scene: the inferred walls' spacing for clouds filtered at ``voxel_size``, and with a
    camera position the free space it saw through (``scene_points``: the whole filtered scene)."""
    spacing = max(voxel_size, COMPLETION_MIN_SPACING)
    return spacing, FreeSpace(scene_points, camera_position, spacing) if camera_position is not None else None


def complete_scene(
    objects: list[ObjectCloud],
    scene_points: np.ndarray,
    camera_position: np.ndarray | None,
    voxel_size: float,
) -> list[ObjectCloud]:
    """Every object with its inferred walls appended after its observed points
    (table frame). With a camera position, walls in the free space it saw
    through (``scene_points``: the whole filtered scene) are carved away."""
    spacing, free_space = scene_completion(scene_points, camera_position, voxel_size)
    return [complete_hidden_sides(obj, spacing, free_space) for obj in objects]
