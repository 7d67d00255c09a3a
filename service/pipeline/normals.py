"""Surface normals, oriented outwards.

With a known camera position every observed point faces the camera, so normals
are turned towards it. Without one (a fused cloud, or a base-frame cloud with no
camera pose) we use what holds for objects on a table: a normal that is mostly
vertical points up (nothing under the objects is visible), and a mostly
horizontal one points away from the vertical axis through the centroid of the
connected piece it belongs to (outwards, for roughly convex objects).
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from service.core.arrays import row_dots


def estimate_normals(
    points: np.ndarray, radius: float, camera_position: np.ndarray | None, max_nn: int = 30
) -> np.ndarray:
    """Unit normals of (N, 3) table-frame points (z up); see the module docstring for orientation."""
    if len(points) == 0:
        return np.zeros((0, 3))
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    pcd.estimate_normals(o3d.geometry.KDTreeSearchParamHybrid(radius=radius, max_nn=max_nn))
    if camera_position is not None:
        pcd.orient_normals_towards_camera_location(np.asarray(camera_position, dtype=np.float64))
        return np.asarray(pcd.normals).copy()
    normals = np.asarray(pcd.normals).copy()
    labels = np.asarray(pcd.cluster_dbscan(eps=2 * radius, min_points=1))
    outward = np.zeros_like(points)
    for label in np.unique(labels):
        mask = labels == label
        outward[mask, :2] = points[mask, :2] - points[mask, :2].mean(axis=0)
    vertical = np.abs(normals[:, 2]) >= 0.5
    reference = np.where(vertical[:, None], np.array([0.0, 0.0, 1.0]), outward)
    flip = row_dots(normals, reference) < 0
    normals[flip] *= -1
    return normals
