"""Stage 1: non-finite points, passthrough crop, voxel grid; outliers (run after the plane).

The outlier rule is the stacked-objects paper's (Sec. 3.1, Eq. 1-2): for each
point p0, U = {p : |p - p0| < epsilon}; d = mean |p - p0| over U. A point with
d > d_thre, or with fewer than ``outlier_min_neighbors`` neighbours in U, is an
outlier. (Open3D's radius filter only counts neighbours; the paper's rule also
looks at how far they are, which is what removes the halo RANSAC leaves.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from service.core.errors import InvalidArgument
from service.core.params import FilterParams


@dataclass(frozen=True)
class FilteredCloud:
    points: np.ndarray  # (M, 3) float64, cloud frame
    counts: dict[str, int]


def drop_non_finite(points: np.ndarray) -> np.ndarray:
    # A NaN or inf coordinate makes a sum non-finite (inf - inf is NaN). The whole
    # array's sum is one contiguous pass (0.3 ms on 294k points, against 4 ms for
    # the per-row sums), so clouds with no bad point, nearly all of them, pay only
    # that; the others find their bad rows by the row sums, with no (N, 3) mask.
    # (Exact for float64 values of float32 range: no sum of them can overflow.)
    with np.errstate(invalid="ignore", over="ignore"):
        if np.isfinite(points.sum()):
            return points
        finite = np.isfinite(points.sum(axis=1))
    return points[finite]


def crop_to_workspace(points: np.ndarray, params: FilterParams) -> np.ndarray:
    if params.workspace is None:
        return points
    lower, upper = np.asarray(params.workspace.lower), np.asarray(params.workspace.upper)
    return points[((points >= lower) & (points <= upper)).all(axis=1)]


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    if voxel_size <= 0:
        return points
    # Open3D indexes voxels with int32: a cloud wider than ~2^31 voxels (one stray point far
    # away, no workspace given) makes it throw; say which field to fix instead.
    # The largest |coordinate| bounds the extent (one flat pass, half the time of three
    # column ranges; numpy's axis-0 reduction of an (N, 3) array is ten times slower):
    # only a cloud that might be too wide gets its exact extent.
    limit = (2**31 - 1) * voxel_size
    bound = 2.0 * float(np.abs(points).max()) if len(points) else 0.0
    extent = max(float(np.ptp(points[:, axis])) for axis in range(3)) if bound >= limit else bound
    if extent >= limit:
        raise InvalidArgument(
            "cloud.points",
            f"the cloud spans {extent:.3g} m, more than a {voxel_size} m voxel grid can index "
            f"({voxel_size * (2**31 - 1):.3g} m); "
            "crop it with the workspace option or drop the far points",
        )
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    return np.asarray(pcd.voxel_down_sample(voxel_size).points)


def mean_distance_outliers(
    points: np.ndarray, radius: float, max_mean_distance: float, min_neighbors: int
) -> np.ndarray:
    """Boolean mask of the points to keep under the paper's mean-neighbour-distance rule."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    tree = cKDTree(points)
    # k nearest within the radius is enough to estimate the mean: beyond ~32
    # neighbours the estimate no longer changes and the query gets slow.
    distances, _ = tree.query(points, k=min(33, len(points)), distance_upper_bound=radius, workers=-1)
    distances = distances.reshape(len(points), -1)[:, 1:]  # drop the point itself
    within = np.isfinite(distances)
    count = within.sum(axis=1)
    mean = np.where(count > 0, np.where(within, distances, 0.0).sum(axis=1) / np.maximum(count, 1), np.inf)
    return (count >= min_neighbors) & (mean <= max_mean_distance)


def filter_cloud(points: np.ndarray, params: FilterParams) -> FilteredCloud:
    counts = {"input": len(points)}
    finite = drop_non_finite(points)
    counts["finite"] = len(finite)
    if len(finite) == 0:
        raise InvalidArgument("cloud.points", f"0 finite points among {len(points)} (all NaN or inf)")
    cropped = crop_to_workspace(finite, params)
    counts["in_workspace"] = len(cropped)
    ws = params.workspace
    if len(cropped) == 0 and ws is not None:  # without a workspace nothing is cropped
        raise InvalidArgument(
            "filter.workspace",
            f"0 finite points after cropping to workspace lower={list(ws.lower)} upper={list(ws.upper)} m "
            f"(cloud spans {finite.min(axis=0).round(3).tolist()} to {finite.max(axis=0).round(3).tolist()})",
        )
    down = voxel_downsample(cropped, params.voxel_size)
    counts["downsampled"] = len(down)
    return FilteredCloud(points=down, counts=counts)


def remove_outliers(points: np.ndarray, params: FilterParams) -> np.ndarray:
    """Mask of points to keep. Algorithm 1 runs this after RANSAC, on the points
    left above the plane: that is where the halo is, and it is far fewer points."""
    return mean_distance_outliers(
        points, params.outlier_radius, params.outlier_mean_distance, params.outlier_min_neighbors
    )
