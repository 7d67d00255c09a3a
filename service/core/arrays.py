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
    return row_norms(points - origin)


def row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N,) dot products of the rows of (N, 3) ``a`` and ``b`` (either may be one (3,)
    vector): ``(a * b).sum(axis=1)`` to the bit, by columns."""
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2]


def row_norms(v: np.ndarray) -> np.ndarray:
    """(N,) Euclidean lengths of the rows of (N, 3) ``v``: ``np.linalg.norm(v, axis=1)``
    to the bit, by columns."""
    return np.sqrt(row_dots(v, v))


def cross_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(N, 3) cross products of the rows of (N, 3) ``a`` and ``b`` (either may be one (3,)
    vector): ``np.cross`` to the bit (the same products and differences), without its
    axis shuffling, which costs more than the arithmetic on a few thousand rows."""
    a0, a1, a2 = a[..., 0], a[..., 1], a[..., 2]
    b0, b1, b2 = b[..., 0], b[..., 1], b[..., 2]
    return np.stack([a1 * b2 - a2 * b1, a2 * b0 - a0 * b2, a0 * b1 - a1 * b0], axis=-1)
