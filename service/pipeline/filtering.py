"""Stage 1: non-finite points, passthrough crop, voxel grid; outliers (run after the plane).

The outlier rule is the stacked-objects paper's (Sec. 3.1, Eq. 1-2): for each
point p0, U = {p : |p - p0| < epsilon}; d = mean |p - p0| over U. A point with
d > d_thre, or with fewer than ``outlier_min_neighbors`` neighbours in U, is an
outlier. (Open3D's radius filter only counts neighbours; the paper's rule also
looks at how far they are, which is what removes the halo RANSAC leaves.)
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import open3d as o3d
from scipy.spatial import cKDTree

from service.core.arrays import in_box
from service.core.errors import InvalidArgument
from service.core.params import FilterParams
from service.pipeline.voxel_grid import voxel_means

# Neighbours the outlier rule's mean distance is taken over, at most.
OUTLIER_NEIGHBOURS = 32


@dataclass(frozen=True)
class FilteredCloud:
    points: np.ndarray  # (M, 3) float64, cloud frame
    counts: dict[str, int]
    colors: np.ndarray | None = None  # (M, 3) float64 in [0, 1], each voxel's mean, when the cloud had rgb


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
    return points[in_box(points, lower, upper)]


def voxel_downsample_colored(
    points: np.ndarray, colors: np.ndarray, voxel_size: float
) -> tuple[np.ndarray, np.ndarray]:
    """``voxel_downsample`` with each voxel's mean colour beside its mean point, averaged in
    the same pass; the points are the same as without colours (tested)."""
    means, mean_colors = _voxel_grid(points, voxel_size, colors)
    assert mean_colors is not None
    return means, mean_colors


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """Open3D's voxel grid: the mean of the points in each ``voxel_size`` cube, in Open3D's
    order, by the compiled grid of ``service.pipeline.voxel_grid`` (the same array to the
    bit, at a fraction of the time) where it can replay that order, else by Open3D."""
    return _voxel_grid(points, voxel_size, None)[0]


def _voxel_grid(
    points: np.ndarray, voxel_size: float, colors: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray | None]:
    if voxel_size <= 0 or len(points) == 0:
        return points, colors
    compiled = voxel_means(points, voxel_size, colors)  # None for a grid too wide for it (checked below)
    if compiled is not None:
        return compiled
    check_voxel_grid_extent(points, voxel_size)
    pcd = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(points))
    if colors is not None:
        pcd.colors = o3d.utility.Vector3dVector(colors)
    down = pcd.voxel_down_sample(voxel_size)
    return np.asarray(down.points), np.asarray(down.colors) if colors is not None else None


def check_voxel_grid_extent(points: np.ndarray, voxel_size: float) -> None:
    """Open3D indexes voxels with int32: a cloud wider than ~2^31 voxels (one stray point far
    away, no workspace given) makes it throw; say which field to fix instead."""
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


def mean_distance_outliers(
    points: np.ndarray, radius: float, max_mean_distance: float, min_neighbors: int
) -> np.ndarray:
    """Boolean mask of the points to keep under the paper's mean-neighbour-distance rule."""
    if len(points) == 0:
        return np.zeros(0, dtype=bool)
    # The mean over the (at most) OUTLIER_NEIGHBOURS nearest within the radius is enough:
    # beyond ~32 neighbours the estimate no longer changes. Every pair within the radius
    # from one k-d tree pass, then each point's nearest by a compiled loop: what a
    # 33-nearest query with that upper bound returns (tested), at a third of its time.
    points = np.ascontiguousarray(points, dtype=np.float64)
    pairs = cKDTree(points).query_pairs(radius, output_type="ndarray")
    nearest = _nearest_within(points, pairs, radius, min(OUTLIER_NEIGHBOURS, len(points) - 1))
    within = np.isfinite(nearest)
    count = within.sum(axis=1)
    mean = np.where(count > 0, np.where(within, nearest, 0.0).sum(axis=1) / np.maximum(count, 1), np.inf)
    return (count >= min_neighbors) & (mean <= max_mean_distance)


@numba.njit(cache=True, nogil=True)
def _nearest_within(points: np.ndarray, pairs: np.ndarray, radius: float, k: int) -> np.ndarray:
    # (N, k): each point's k smallest distances to the others closer than ``radius``
    # (strictly, as a k-d tree query's upper bound), ascending, inf-padded. ``pairs``:
    # every (i, j), i < j, within the radius (inclusive).
    n = points.shape[0]
    out = np.full((n, k), np.inf)
    filled = np.zeros(n, dtype=np.int64)
    if k == 0:
        return out
    for e in range(pairs.shape[0]):
        i, j = pairs[e, 0], pairs[e, 1]
        dx, dy, dz = points[i, 0] - points[j, 0], points[i, 1] - points[j, 1], points[i, 2] - points[j, 2]
        d = np.sqrt(dx * dx + dy * dy + dz * dz)
        if d >= radius:
            continue
        for a in (i, j):
            # insert into a's ascending row, dropping its largest when full
            m = filled[a]
            if m == k and d >= out[a, k - 1]:
                continue
            slot = m if m < k else k - 1
            while slot > 0 and out[a, slot - 1] > d:
                out[a, slot] = out[a, slot - 1]
                slot -= 1
            out[a, slot] = d
            if m < k:
                filled[a] = m + 1
    return out


def filter_cloud(points: np.ndarray, params: FilterParams, rgb: np.ndarray | None = None) -> FilteredCloud:
    """Drop non-finite points, crop to the workspace, voxel-grid: the first stage.
    ``rgb`` (N, 3) uint8, when the cloud has colour, follows its points (each voxel's mean)."""
    if rgb is not None:
        return _filter_colored(points, rgb, params)
    counts = {"input": len(points)}
    finite = drop_non_finite(points)
    counts["finite"] = len(finite)
    if len(finite) == 0:
        raise InvalidArgument("cloud.points", f"0 finite points among {len(points)} (all NaN or inf)")
    cropped = crop_to_workspace(finite, params)
    counts["in_workspace"] = len(cropped)
    _check_not_all_cropped(cropped, finite, params)
    down = voxel_downsample(cropped, params.voxel_size)
    counts["downsampled"] = len(down)
    return FilteredCloud(points=down, counts=counts)


def _filter_colored(points: np.ndarray, rgb: np.ndarray, params: FilterParams) -> FilteredCloud:
    """``filter_cloud`` with the colours carried along by masks (a cloud with colour pays
    for the row masks that the colourless path avoids)."""
    counts = {"input": len(points)}
    with np.errstate(invalid="ignore", over="ignore"):
        keep = np.isfinite(points.sum(axis=1))
    finite, colors = points[keep], rgb[keep].astype(np.float64) / 255.0
    counts["finite"] = len(finite)
    if len(finite) == 0:
        raise InvalidArgument("cloud.points", f"0 finite points among {len(points)} (all NaN or inf)")
    if params.workspace is not None:
        inside = in_box(finite, np.asarray(params.workspace.lower), np.asarray(params.workspace.upper))
        cropped, colors = finite[inside], colors[inside]
    else:
        cropped = finite
    counts["in_workspace"] = len(cropped)
    _check_not_all_cropped(cropped, finite, params)
    down, down_colors = voxel_downsample_colored(cropped, colors, params.voxel_size)
    counts["downsampled"] = len(down)
    return FilteredCloud(points=down, counts=counts, colors=down_colors)


def _check_not_all_cropped(cropped: np.ndarray, finite: np.ndarray, params: FilterParams) -> None:
    ws = params.workspace
    if len(cropped) == 0 and ws is not None:  # without a workspace nothing is cropped
        raise InvalidArgument(
            "filter.workspace",
            f"0 finite points after cropping to workspace lower={list(ws.lower)} upper={list(ws.upper)} m "
            f"(cloud spans {finite.min(axis=0).round(3).tolist()} to {finite.max(axis=0).round(3).tolist()})",
        )


def remove_outliers(points: np.ndarray, params: FilterParams) -> np.ndarray:
    """Mask of points to keep. Algorithm 1 runs this after RANSAC, on the points
    left above the plane: that is where the halo is, and it is far fewer points."""
    return mean_distance_outliers(
        points, params.outlier_radius, params.outlier_mean_distance, params.outlier_min_neighbors
    )
