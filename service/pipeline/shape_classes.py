"""Stacked-object shape classes: the SOCN classifier's numpy side.

The stacked-objects paper (Sec. 3.2) classifies each segmented object with SOCN:
PointConvSSN (PointConv on radius-grouped neighbourhoods, its inverse density
adjusted by the object's visible volume V, Eq. 3-5) then TransformerSSN (Eq. 6-9).
Everything that is not learned runs here, in numpy, and is the SAME code the
training set is built with (``models/socn/dataset.py`` calls
``prepare_classifier_input``), so training and serving see identical inputs; the
ONNX graph gets the grouped tensors and does only the learned parts.

``prepare_classifier_input(points_table)``, for one object's (n, 3) points in the
table frame (z up, table at z = 0, m):

1. V = ``visible_volume`` (Eq. 4) on the points as observed, m^3;
2. centre on the mean, scale into the unit sphere (the largest distance from the
   mean -> 1; orientation kept: z stays up, which tells a pyramid's apex);
3. ``num_points`` points by a seeded draw (without replacement when there are
   enough, else all of them plus repeats): deterministic for a given cloud;
4. ``num_centroids`` centroids by farthest-point sampling (first: the point
   farthest from the mean), then ordered by height (z, ties by x, y), so the
   transformer's learned position embedding means "height rank";
5. ball query: for each centroid the ``neighbors`` nearest points within ``radius``
   (normalised units), padded with the nearest one (PointNet++'s rule);
6. per point, PointConv's inverse density: a Gaussian kernel density estimate
   (bandwidth ``bandwidth``, normalised units) over the sampled points, inverted,
   then divided by its maximum in each neighbourhood (PointConv's density scale).

Output (one object; ``stack_inputs`` batches them), float32:
``grouped_xyz`` (M, K, 3) neighbour - centroid, divided by ``radius``;
``grouped_points`` (M, K, 3) the neighbours' normalised coordinates (the first
layer's features); ``grouped_density`` (M, K, 1); ``visible_volume`` (1,) m^3.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import asdict, dataclass
from typing import Any, Protocol

import numba
import numpy as np

from service.core.arrays import row_dots
from service.pipeline.kernel_math import blas_dot3
from service.pipeline.objects import ObjectCloud

SHAPE_CLASSES: tuple[str, ...] = ("cube", "cylinder", "pyramid", "other")

# Eq. 4's grid: slices of DZ along z, cells of DS x DS in each slice. 5 mm = the
# service's voxel grid (FilterParams.voxel_size): finer cells would count the gaps
# between voxel centres as empty, coarser ones blur 3-5 cm objects.
VISIBLE_VOLUME_DZ = 0.005  # m
VISIBLE_VOLUME_DS = 0.005  # m


def visible_volume(points_table: np.ndarray, dz: float = VISIBLE_VOLUME_DZ, ds: float = VISIBLE_VOLUME_DS) -> float:
    """Eq. 4, V = ∬ 1 ds dz: slice the points (n, 3), m, table frame, into slices of
    ``dz`` along z; a slice's area is the number of ``ds`` x ``ds`` cells holding a
    point times ds^2; V = sum of the areas times dz, m^3. On a solid (filled) cloud
    this is the solid's volume to the grid's resolution; on a camera's view, the
    volume of the visible surface's cells, which shrinks as occlusion hides more of
    the object (the paper's use of it)."""
    points = np.asarray(points_table, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        return 0.0
    cells = np.floor(points / np.array([ds, ds, dz])).astype(np.int64)
    cells -= cells.min(axis=0)
    extent = cells.max(axis=0) + 1
    occupied = len(np.unique((cells[:, 0] * extent[1] + cells[:, 1]) * extent[2] + cells[:, 2]))  # one key per cell
    return float(occupied * ds * ds * dz)


@dataclass(frozen=True)
class ClassifierInputParams:
    """Preprocessing sizes, in the normalised (unit-sphere) frame where lengths
    appear. Small enough to classify every object of a request on a CPU within the
    plan budget; written into the model card and read back."""

    num_points: int = 256  # N, points per object after the draw
    num_centroids: int = 64  # M, PointConv neighbourhoods (farthest-point sampled)
    neighbors: int = 16  # K, points per neighbourhood
    radius: float = 0.3  # ball query radius, unit sphere = 1
    bandwidth: float = 0.1  # Gaussian KDE bandwidth (PointConv's first layer uses 0.1)
    seed: int = 0  # the draw's seed: the same cloud always gives the same input
    volume_dz: float = VISIBLE_VOLUME_DZ
    volume_ds: float = VISIBLE_VOLUME_DS

    @classmethod
    def from_card(cls, preprocessing: Mapping[str, Any]) -> ClassifierInputParams:
        fields = cls.__dataclass_fields__
        return cls(**{k: type(getattr(cls(), k))(v) for k, v in preprocessing.items() if k in fields})

    def to_card(self) -> dict[str, Any]:
        return asdict(self)


INPUT_NAMES: tuple[str, ...] = ("grouped_xyz", "grouped_points", "grouped_density", "visible_volume")


def squared_distances(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(len(a), len(b)) squared distances of the rows of (n, 3) ``a`` and (m, 3) ``b``:
    |a_i|^2 + |b_j|^2 - 2 a_i . b_j, clipped at 0."""
    a = np.ascontiguousarray(a, dtype=np.float64)
    b = np.ascontiguousarray(b, dtype=np.float64)
    return _squared_distances(a, b, row_dots(a, a), row_dots(b, b))


@numba.njit(cache=True, nogil=True)
def _squared_distances(a: np.ndarray, b: np.ndarray, a_sq: np.ndarray, b_sq: np.ndarray) -> np.ndarray:
    # What np.maximum(a_sq[:, None] + b_sq[None, :] - 2.0 * (a @ b.T), 0.0) gives, in one
    # pass: the product of two 3-column matrices was most of the classifier input's time
    # in BLAS's set-up and the four (n, m) temporaries. ``blas_dot3`` gives its bits
    # (the plans' fingerprints hold).
    out = np.empty((a.shape[0], b.shape[0]))
    for i in range(a.shape[0]):
        a0, a1, a2 = a[i, 0], a[i, 1], a[i, 2]
        for j in range(b.shape[0]):
            dot = blas_dot3(a0, a1, a2, b[j, 0], b[j, 1], b[j, 2])
            value = (a_sq[i] + b_sq[j]) - 2.0 * dot
            out[i, j] = value if value >= 0.0 else 0.0
    return out


def farthest_point_sample(points: np.ndarray, count: int, pair_d2: np.ndarray | None = None) -> np.ndarray:
    """(count,) indices into points (n, 3), farthest-point order, starting from the
    point farthest from the mean (deterministic). ``pair_d2``: their (n, n) squared
    distances, when already known."""
    pair_d2 = squared_distances(points, points) if pair_d2 is None else pair_d2
    centred = points - points.mean(axis=0)
    first = int(np.argmax(row_dots(centred, centred)))
    return _farthest_from(np.ascontiguousarray(pair_d2), first, min(count, len(points)))


@numba.njit(cache=True, nogil=True)
def _farthest_from(pair_d2: np.ndarray, first: int, count: int) -> np.ndarray:
    # The farthest-point loop compiled (a Python loop of 64 numpy calls per object before);
    # argmax takes the first of equal maxima, as numpy's.
    chosen = np.empty(count, dtype=np.int64)
    chosen[0] = first
    nearest = pair_d2[first].copy()
    for i in range(1, count):
        best = 0
        for j in range(nearest.shape[0]):
            if nearest[j] > nearest[best]:
                best = j
        chosen[i] = best
        for j in range(nearest.shape[0]):
            nearest[j] = min(nearest[j], pair_d2[best, j])
    return chosen


def normalised_sample(points_table: np.ndarray, params: ClassifierInputParams = ClassifierInputParams()) -> np.ndarray:
    """Steps 2-3: (n >= 1, 3) table-frame points (m) -> (num_points, 3) float64,
    centred on their mean, in the unit sphere, drawn with ``params.seed``."""
    points = np.asarray(points_table, dtype=np.float64).reshape(-1, 3)
    if len(points) == 0:
        raise ValueError("an object needs at least one point")
    centred = points - points.mean(axis=0)
    scale = float(np.sqrt(row_dots(centred, centred).max()))
    normalised = centred / max(scale, 1e-9)
    rng = np.random.default_rng(params.seed)
    n, N = len(normalised), params.num_points
    if n >= N:
        index = np.sort(rng.choice(n, N, replace=False))
    else:  # all of them, then repeats (the density estimate down-weights the copies)
        index = np.concatenate([np.arange(n), rng.choice(n, N - n, replace=True)])
    return normalised[index]


def prepare_classifier_input(
    points_table: np.ndarray, params: ClassifierInputParams = ClassifierInputParams()
) -> dict[str, np.ndarray]:
    """One object's (n >= 1, 3) table-frame points (m) -> the network's inputs (see the
    module docstring), float32, without the batch axis."""
    sampled = normalised_sample(points_table, params)
    volume = visible_volume(
        np.asarray(points_table, dtype=np.float64).reshape(-1, 3), params.volume_dz, params.volume_ds
    )
    N = len(sampled)

    pair = squared_distances(sampled, sampled)  # (N, N)
    centre_index = farthest_point_sample(sampled, params.num_centroids, pair)
    centre_index = centre_index[np.arange(params.num_centroids) % len(centre_index)]  # (repeats if N < M)
    centroids = sampled[centre_index]
    order = np.lexsort((centroids[:, 1], centroids[:, 0], centroids[:, 2]))
    centroids, centre_index = centroids[order], centre_index[order]

    d2 = pair[centre_index]  # (M, N): centroids are sampled points
    K = min(params.neighbors, N)
    nearest = np.argpartition(d2, K - 1, axis=1)[:, :K]
    nearest = np.take_along_axis(
        nearest, np.argsort(np.take_along_axis(d2, nearest, axis=1), axis=1, kind="stable"), axis=1
    )
    outside = np.take_along_axis(d2, nearest, axis=1) > params.radius**2
    nearest = np.where(outside, nearest[:, :1], nearest)  # pad with the nearest (the centroid itself)

    density = np.exp(pair * (-0.5 / params.bandwidth**2)).mean(axis=1) / (2 * np.pi * params.bandwidth**2) ** 1.5
    inverse = 1.0 / density
    grouped_inverse = inverse[nearest]
    grouped_inverse = grouped_inverse / grouped_inverse.max(axis=1, keepdims=True)

    neighbours = sampled[nearest]  # (M, K, 3)
    return {
        "grouped_xyz": ((neighbours - centroids[:, None, :]) / params.radius).astype(np.float32),
        "grouped_points": neighbours.astype(np.float32),
        "grouped_density": grouped_inverse[..., None].astype(np.float32),
        "visible_volume": np.array([volume], dtype=np.float32),
    }


def stack_inputs(inputs: Sequence[Mapping[str, np.ndarray]]) -> dict[str, np.ndarray]:
    """Per-object input dicts -> one batch (B, ...) per input name."""
    return {name: np.stack([x[name] for x in inputs]) for name in INPUT_NAMES}


@dataclass(frozen=True)
class ShapeLabel:
    """One object's class: ``shape_class`` in SHAPE_CLASSES (the argmax),
    ``confidence`` its probability, ``probabilities`` class -> probability."""

    shape_class: str
    confidence: float
    probabilities: dict[str, float]


class ShapeModel(Protocol):
    """What ``classify_objects`` needs of ``service.runtime.onnx_model.OnnxModel``."""

    @property
    def classes(self) -> tuple[str, ...]: ...

    @property
    def preprocessing(self) -> dict[str, Any]: ...

    def run(self, inputs: Mapping[str, np.ndarray]) -> np.ndarray: ...


def classify_objects(objects: Sequence[ObjectCloud], model: ShapeModel) -> list[ShapeLabel]:
    """Classify every object (table-frame points) in ONE onnxruntime call; one label
    per object, in order. The preprocessing parameters come from the model's card."""
    params = ClassifierInputParams.from_card(model.preprocessing)
    return labels_from_inputs([prepare_classifier_input(obj.points, params) for obj in objects], model)


def labels_from_inputs(inputs: Sequence[Mapping[str, np.ndarray]], model: ShapeModel) -> list[ShapeLabel]:
    """``classify_objects`` from the objects' ``prepare_classifier_input`` results (made
    with the card's ``ClassifierInputParams``), in one onnxruntime call."""
    if not inputs:
        return []
    probabilities = np.asarray(model.run(stack_inputs(inputs)), dtype=np.float64)
    classes = model.classes or SHAPE_CLASSES
    labels = []
    for row in probabilities:
        best = int(np.argmax(row))
        labels.append(
            ShapeLabel(
                shape_class=classes[best],
                confidence=float(row[best]),
                probabilities={c: float(p) for c, p in zip(classes, row)},
            )
        )
    return labels
