"""Reductions over (N, 3) point arrays that numpy does slowly.

numpy reduces a C-ordered (N, 3) array along axis 0 with a strided inner loop over
rows, and along axis 1 with one tiny loop per row, both far slower than the same
reduction over a contiguous transposed copy or over the three columns. These give
the same values (min, max and comparisons are exact).
"""

from __future__ import annotations

import numpy as np


def column_bounds(points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(lo (3,), hi (3,)): the per-column minimum and maximum of (N >= 1, 3) ``points``."""
    columns = np.ascontiguousarray(points.T)
    return columns.min(axis=1), columns.max(axis=1)


def in_box(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) bool: lo <= point <= hi in every column of (N, 3) ``points``."""
    x, y, z = points[:, 0], points[:, 1], points[:, 2]
    return (x >= lo[0]) & (x <= hi[0]) & (y >= lo[1]) & (y <= hi[1]) & (z >= lo[2]) & (z <= hi[2])


def distances_from(points: np.ndarray, origin: np.ndarray) -> np.ndarray:
    """(N,) Euclidean distances of (N, 3) ``points`` from ``origin`` (3,): what
    ``np.linalg.norm(points - origin, axis=1)`` gives, to the bit (the same squares
    summed in the same order), by columns."""
    dx, dy, dz = points[:, 0] - origin[0], points[:, 1] - origin[1], points[:, 2] - origin[2]
    return np.sqrt(dx * dx + dy * dy + dz * dz)
