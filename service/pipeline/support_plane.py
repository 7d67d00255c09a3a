"""Stage 2a: the support plane (table) by RANSAC, and which way is up.

The plane with the most inliers is the support. Its normal is turned to point
at the side where the objects are: where most of the non-plane points over the
plane's own inliers (inside their convex hull, seen along the normal) lie, which is
also the camera's side for any single view; when the camera position is known it
breaks ties. Only those over the table count: a camera above a table sees nothing
under its top, but past its edge it may see the table's front and the floor below,
and under a small or low object alone those outnumbered the object and turned the
table over (``graspd bench completion``, single scenes, seed 0, 20 objects a family:
the object was in no segment in 22 of 200 views counting every non-plane point, 10
counting those over the table, 8 of them thin plates lying flat, lower than
``min_height``). The count runs only where something lies below the plane or the camera
is under it (otherwise it cannot change the answer); run on every plan it cost 1.6 ms
(the stage's median 3.6 -> 5.2 ms on the standard scene, ``COMMON_ARGS="--repeats 15
--sizes 20000 --scorers success --quiet" scripts/compare_latency.sh 5fd47a2 3``, on 2
cores), and with that guard the same command reads 3.5 -> 3.6 ms there. From it we build
``T_table_cloud``: table frame z = plane normal (up), origin on the plane under the
cloud's centroid. Every later stage works in the
table frame, so "above", "height" and "approach from above" mean the same thing
whether the cloud came in the robot base frame or the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from scipy.spatial.transform import Rotation

from service.core.arrays import cross_rows, row_dots, row_norms
from service.core.errors import InvalidArgument
from service.core.params import SegmentParams
from service.core.transform import Transform
from service.pipeline.kernel_math import blas_dot3


@dataclass(frozen=True)
class SupportPlane:
    plane: np.ndarray  # (a, b, c, d) in the cloud frame, unit normal (a, b, c) pointing up
    inliers: np.ndarray  # indices into the points passed in
    T_table_cloud: Transform  # maps cloud-frame points to the table frame (z up, table z = 0)


def _plane_axes(normal: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """x, y completing the unit ``normal`` to a right-handed orthonormal frame (deterministic)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x_axis = np.cross(helper, normal)
    x_axis /= np.linalg.norm(x_axis)
    return x_axis, np.cross(normal, x_axis)


def _frame_from_normal(normal: np.ndarray, origin: np.ndarray) -> Transform:
    """T_cloud_table with z = normal; x, y any orthonormal completion (deterministic)."""
    x_axis, y_axis = _plane_axes(normal)
    return Transform(Rotation.from_matrix(np.column_stack([x_axis, y_axis, normal])), origin)


RANSAC_SCORING_POINTS = 1024  # hypotheses are scored on a random subset (the table dominates)


def ransac_plane(
    points: np.ndarray, distance: float, iterations: int, rng: np.random.Generator
) -> tuple[np.ndarray | None, np.ndarray]:
    """Plane (a, b, c, d) with unit normal and its inlier indices, or (None, []) if degenerate.

    Our own RANSAC rather than Open3D's ``segment_plane``: that one draws from a
    process-wide RNG across threads, so the same request could find a slightly
    different plane, and concurrent requests would race on the seed. Here every
    draw comes from the request's generator, all hypotheses are scored at once
    on a random subset (vectorised), and the winner is refined by least squares
    on all its inliers.
    """
    n = len(points)
    triples = rng.integers(0, n, size=(iterations, 3))
    a, b, c = points[triples[:, 0]], points[triples[:, 1]], points[triples[:, 2]]
    normals = cross_rows(b - a, c - a)
    lengths = row_norms(normals)
    valid = lengths > 1e-12
    if not valid.any():
        return None, np.zeros(0, dtype=np.int64)
    normals, a = normals[valid] / lengths[valid, None], a[valid]
    offsets = -row_dots(normals, a)
    subset = points if n <= RANSAC_SCORING_POINTS else points[rng.integers(0, n, RANSAC_SCORING_POINTS)]
    support = _support_counts(np.ascontiguousarray(subset, dtype=np.float64), normals, offsets, distance)
    best = int(np.argmax(support))  # first of the best: deterministic
    normal, offset = normals[best], offsets[best]
    inliers = np.flatnonzero(np.abs(points @ normal + offset) <= distance)
    if len(inliers) >= 3:
        # least-squares refinement: the normal is the direction of least variance
        centre = points[inliers].mean(axis=0)
        _, singular, vt = np.linalg.svd(points[inliers] - centre, full_matrices=False)
        if singular[1] > 1e-9:  # not collinear
            refined = vt[2] if vt[2] @ normal >= 0 else -vt[2]
            normal, offset = refined, -float(refined @ centre)
            inliers = np.flatnonzero(np.abs(points @ normal + offset) <= distance)
    if not np.isfinite(normal).all():
        return None, np.zeros(0, dtype=np.int64)
    return np.append(normal, offset), inliers


@numba.njit(cache=True, nogil=True)
def _support_counts(subset: np.ndarray, normals: np.ndarray, offsets: np.ndarray, distance: float) -> np.ndarray:
    # (H,) how many of the (S, 3) ``subset`` lie within ``distance`` of each hypothesis:
    # what (np.abs(subset @ normals.T + offsets) <= distance).sum(axis=0) counts, without
    # the (S, H) products (a BLAS call and three temporaries, most of RANSAC's time);
    # ``blas_dot3`` gives the product's bits, so the same counts.
    out = np.zeros(normals.shape[0], dtype=np.int64)
    for h in range(normals.shape[0]):
        n0, n1, n2, offset = normals[h, 0], normals[h, 1], normals[h, 2], offsets[h]
        count = 0
        for p in range(subset.shape[0]):
            value = blas_dot3(subset[p, 0], subset[p, 1], subset[p, 2], n0, n1, n2)
            count += abs(value + offset) <= distance
        out[h] = count
    return out


# m: a point counts as over the table this far inside its inliers' hull, so that the
# table's own front face, seen just under its edge, does not
OVER_TABLE_MARGIN = 0.01
# The hull as the half-planes of its support function in this many directions: at most
# 0.5% of its radius outside the true hull between them, a tenth of the margin at a metre.
OVER_TABLE_DIRECTIONS = 32


def _over_inliers(points: np.ndarray, inliers: np.ndarray, normal: np.ndarray) -> np.ndarray:
    """(N,) bool: which ``points`` lie over the plane's ``inliers``, i.e. inside their
    convex hull seen along ``normal``, ``OVER_TABLE_MARGIN`` from its edges."""
    x_axis, y_axis = _plane_axes(normal)
    angles = np.arange(OVER_TABLE_DIRECTIONS) * (2 * np.pi / OVER_TABLE_DIRECTIONS)
    directions = np.outer(np.cos(angles), x_axis) + np.outer(np.sin(angles), y_axis)  # (D, 3), in the plane
    # (D, N) and a reduction along its rows: along the columns of (N, D) it is several times slower
    reach = (directions @ inliers.T).max(axis=1)
    return ((directions @ points.T) <= (reach - OVER_TABLE_MARGIN)[:, None]).all(axis=0)


def find_support_plane(
    points: np.ndarray,
    params: SegmentParams,
    rng: np.random.Generator,
    camera_position: np.ndarray | None = None,
) -> SupportPlane:
    if len(points) < 3:
        raise InvalidArgument(
            "cloud.points", f"{len(points)} points left after filtering; need at least 3 to find the support plane"
        )
    plane, inliers = ransac_plane(points, params.plane_distance, params.plane_iterations, rng)
    if plane is None:
        raise InvalidArgument(
            "cloud.points", f"no support plane in {len(points)} points after filtering (they are collinear or coincide)"
        )

    signed = points @ plane[:3] + plane[3]
    off = np.abs(signed) > params.min_height
    off_plane = signed[off]
    camera_below = camera_position is not None and float(camera_position @ plane[:3] + plane[3]) < 0
    # With nothing below the plane and no camera under it, counting only the points over the
    # table cannot change the answer, so that count is left out.
    if (off_plane < 0).any() or camera_below:
        off_plane = off_plane[_over_inliers(points[off], points[inliers], plane[:3])]
    above, below = int((off_plane > 0).sum()), int((off_plane < 0).sum())
    if camera_position is not None and abs(above - below) <= 0.1 * max(above + below, 1):
        flip = camera_below
    else:
        flip = below > above
    if flip:
        plane = -plane

    normal = plane[:3]
    centroid = points.mean(axis=0)
    origin = centroid - (centroid @ normal + plane[3]) * normal
    T_cloud_table = _frame_from_normal(normal, origin)
    return SupportPlane(plane=plane, inliers=inliers, T_table_cloud=T_cloud_table.inverse())
