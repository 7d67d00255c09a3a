"""Stage 2a: the support plane (table) by RANSAC, and which way is up.

The plane with the most inliers is the support. Its normal is turned to point
at the side where the objects are (most non-plane points), which is also the
camera's side for any single view; when the camera position is known it breaks
ties. From it we build ``T_table_cloud``: table frame z = plane normal (up),
origin on the plane under the cloud's centroid. Every later stage works in the
table frame, so "above", "height" and "approach from above" mean the same thing
whether the cloud came in the robot base frame or the camera frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial.transform import Rotation

from service.errors import InvalidArgument
from service.params import SegmentParams
from service.transform import Transform


@dataclass(frozen=True)
class SupportPlane:
    plane: np.ndarray  # (a, b, c, d) in the cloud frame, unit normal (a, b, c) pointing up
    inliers: np.ndarray  # indices into the points passed in
    T_table_cloud: Transform  # maps cloud-frame points to the table frame (z up, table z = 0)


def _frame_from_normal(normal: np.ndarray, origin: np.ndarray) -> Transform:
    """T_cloud_table with z = normal; x, y any orthonormal completion (deterministic)."""
    helper = np.array([1.0, 0.0, 0.0]) if abs(normal[0]) < 0.9 else np.array([0.0, 1.0, 0.0])
    x_axis = np.cross(helper, normal)
    x_axis /= np.linalg.norm(x_axis)
    y_axis = np.cross(normal, x_axis)
    return Transform(Rotation.from_matrix(np.column_stack([x_axis, y_axis, normal])), origin)


def find_support_plane(
    points: np.ndarray,
    params: SegmentParams,
    rng: np.random.Generator,
    camera_position: np.ndarray | None = None,
) -> SupportPlane:
    if len(points) < 3:
        raise InvalidArgument("cloud.points", f"{len(points)} points left after filtering; need at least 3 to find the support plane")
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    # Open3D's RANSAC draws from its own global RNG; seed it from the request's
    # generator so the same request always finds the same plane.
    o3d.utility.random.seed(int(rng.integers(0, 2**31 - 1)))
    plane, inliers = pcd.segment_plane(
        distance_threshold=params.plane_distance, ransac_n=3, num_iterations=params.plane_iterations
    )
    plane = np.asarray(plane, dtype=np.float64)
    norm = float(np.linalg.norm(plane[:3]))
    if not np.isfinite(plane).all() or norm < 1e-9:
        raise InvalidArgument("cloud.points", f"no support plane in {len(points)} points after filtering (they are collinear or coincide)")
    plane /= norm
    inliers = np.asarray(inliers, dtype=np.int64)

    signed = points @ plane[:3] + plane[3]
    off_plane = signed[np.abs(signed) > params.min_height]
    above, below = int((off_plane > 0).sum()), int((off_plane < 0).sum())
    if camera_position is not None and abs(above - below) <= 0.1 * max(above + below, 1):
        flip = float(camera_position @ plane[:3] + plane[3]) < 0
    else:
        flip = below > above
    if flip:
        plane = -plane

    normal = plane[:3]
    centroid = points.mean(axis=0)
    origin = centroid - (centroid @ normal + plane[3]) * normal
    T_cloud_table = _frame_from_normal(normal, origin)
    return SupportPlane(plane=plane, inliers=inliers, T_table_cloud=T_cloud_table.inverse())
