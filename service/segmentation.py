"""Stage 2b: split the points above the support plane into object instances.

PLACEHOLDER until the convexity (LCCP-style) method lands: DBSCAN only.
"""

from __future__ import annotations

import numpy as np
import open3d as o3d

from service.params import SegmentParams


def segment_instances(points: np.ndarray, normals: np.ndarray, params: SegmentParams) -> np.ndarray:
    """Label (N, 3) points in the table frame (z up, table at z = 0, all above it).

    ``normals`` are unit normals oriented outwards (towards the viewer). Returns
    (N,) int64 labels, -1 for points in no instance, then the paper's Algorithm 1
    filters applied (see ``filter_segments``), labels renumbered 0..K-1.
    """
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    labels = np.asarray(pcd.cluster_dbscan(eps=params.dbscan_eps, min_points=params.dbscan_min_points), dtype=np.int64)
    return filter_segments(points, labels, params)


def filter_segments(points: np.ndarray, labels: np.ndarray, params: SegmentParams) -> np.ndarray:
    """Algorithm 1, lines 7-14: keep a segment when its mean height is below
    ``max_mean_height`` and it has more than ``min_points`` points; renumber."""
    out = np.full(len(labels), -1, dtype=np.int64)
    next_id = 0
    for label in np.unique(labels[labels >= 0]):
        mask = labels == label
        if mask.sum() > params.min_points and points[mask, 2].mean() < params.max_mean_height:
            out[mask] = next_id
            next_id += 1
    return out
