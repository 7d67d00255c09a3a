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
from scipy.spatial import cKDTree

from service.core.arrays import in_box
from service.core.errors import InvalidArgument
from service.core.params import FilterParams

# Neighbours the outlier rule's mean distance is taken over, at most.
OUTLIER_NEIGHBOURS = 32
# An empty slot of the voxel hash table (no voxel index is negative).
_EMPTY = -1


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
    return points[in_box(points, lower, upper)]


def voxel_downsample(points: np.ndarray, voxel_size: float) -> np.ndarray:
    """The mean of the points in each ``voxel_size`` cube of a grid anchored half a voxel
    below the cloud's minimum: Open3D's ``voxel_down_sample``, value for value (the same
    voxels, each the same sum in the same order over its points), in the order of the
    voxels' grid indices instead of Open3D's hash-table order."""
    if voxel_size <= 0 or len(points) == 0:
        return points
    points = np.ascontiguousarray(points, dtype=np.float64)
    low, high = _bounds(points)
    # The grid is indexed with int32 per axis, as Open3D's: a cloud wider than ~2^31
    # voxels (one stray point far away, no workspace given) cannot be; say which field
    # to fix.
    extent = float((high - low).max())
    if extent >= (2**31 - 1) * voxel_size:
        raise InvalidArgument(
            "cloud.points",
            f"the cloud spans {extent:.3g} m, more than a {voxel_size} m voxel grid can index "
            f"({voxel_size * (2**31 - 1):.3g} m); "
            "crop it with the workspace option or drop the far points",
        )
    low -= voxel_size * 0.5  # Open3D's grid origin
    span = np.floor((high - low) / voxel_size).astype(np.int64) + 1
    if float(span[0]) * float(span[1]) * float(span[2]) >= 2.0**62:
        raise InvalidArgument(
            "cloud.points",
            f"the cloud spans {(high - low).round(1).tolist()} m: a {voxel_size} m voxel grid over that has "
            f"{float(span[0]) * float(span[1]) * float(span[2]):.3g} voxels, more than it can index (2^62); "
            "crop it with the workspace option or drop the far points",
        )
    means, keys = _voxel_means(points, low, float(voxel_size), span[1], span[2])
    # In the grid's (x, y, z) index order (the keys' order): what comes out does not
    # hang on the order the points came in (nor does anything after it), so a shuffled
    # cloud plans alike.
    return means[np.argsort(keys)]


@numba.njit(cache=True, nogil=True)
def _bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    # Per-axis min and max in one pass (numpy's axis-0 reductions of an (N, 3) array
    # take ten times as long).
    low, high = points[0].copy(), points[0].copy()
    for p in range(points.shape[0]):
        for axis in range(3):
            low[axis] = min(low[axis], points[p, axis])
            high[axis] = max(high[axis], points[p, axis])
    return low, high


@numba.njit(cache=True, nogil=True)
def _voxel_means(
    points: np.ndarray, low: np.ndarray, voxel_size: float, span_y: int, span_z: int
) -> tuple[np.ndarray, np.ndarray]:
    # One pass over the points with an open-addressing hash table from voxel to output
    # row (Open3D's std::unordered_map is most of its time), keyed by the voxel's
    # (i * span_y + j) * span_z + k. No fastmath: the voxel of a point and the means
    # must be Open3D's to the bit. Returns the means and their keys, in the order the
    # voxels were first met.
    n = points.shape[0]
    low_x, low_y, low_z = low[0], low[1], low[2]
    bits = 12
    table_key = np.full(1 << bits, _EMPTY, dtype=np.int64)
    table_row = np.empty(1 << bits, dtype=np.int32)
    sums = np.empty((n, 3))
    counts = np.empty(n, dtype=np.int64)
    keys = np.empty(n, dtype=np.int64)
    used = 0
    last, row = np.int64(_EMPTY), 0
    for p in range(n):
        x, y, z = points[p, 0], points[p, 1], points[p, 2]
        i = np.int64(np.floor((x - low_x) / voxel_size))
        j = np.int64(np.floor((y - low_y) / voxel_size))
        k = np.int64(np.floor((z - low_z) / voxel_size))
        key = (i * span_y + j) * span_z + k
        if key != last:  # scans meet the same voxel again and again
            if 2 * (used + 1) > table_key.shape[0]:  # keep the table at most half full
                bits += 1
                table_key, table_row = _grow(table_key, table_row, bits)
            mask = (1 << bits) - 1
            slot = _slot(key, bits)
            while True:
                if table_key[slot] == _EMPTY:
                    row = used
                    used += 1
                    table_key[slot], table_row[slot], keys[row] = key, row, key
                    sums[row, 0], sums[row, 1], sums[row, 2], counts[row] = 0.0, 0.0, 0.0, 0
                    break
                if table_key[slot] == key:
                    row = int(table_row[slot])
                    break
                slot = (slot + 1) & mask
            last = key
        sums[row, 0] += x
        sums[row, 1] += y
        sums[row, 2] += z
        counts[row] += 1
    out = np.empty((used, 3))
    for row in range(used):
        out[row, 0] = sums[row, 0] / counts[row]
        out[row, 1] = sums[row, 1] / counts[row]
        out[row, 2] = sums[row, 2] / counts[row]
    return out, keys[:used]


@numba.njit(cache=True, nogil=True)
def _slot(key: np.int64, bits: int) -> np.int64:
    # Fibonacci hashing: the top bits of key * 2^64 / phi (wrapping).
    return np.int64((np.uint64(key) * np.uint64(0x9E3779B97F4A7C15)) >> np.uint64(64 - bits))


@numba.njit(cache=True, nogil=True)
def _grow(table_key: np.ndarray, table_row: np.ndarray, bits: int) -> tuple[np.ndarray, np.ndarray]:
    new_key = np.full(1 << bits, _EMPTY, dtype=np.int64)
    new_row = np.empty(1 << bits, dtype=np.int32)
    mask = (1 << bits) - 1
    for old in range(table_key.shape[0]):
        if table_key[old] == _EMPTY:
            continue
        slot = _slot(table_key[old], bits)
        while new_key[slot] != _EMPTY:
            slot = (slot + 1) & mask
        new_key[slot] = table_key[old]
        new_row[slot] = table_row[old]
    return new_key, new_row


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
