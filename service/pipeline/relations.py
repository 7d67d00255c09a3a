"""Relations between stacked objects: the stacked-objects paper's Sections 4.1-4.2.

Spatial features (Sec. 4.1), per segmented object, in the table frame (z up,
table at z = 0, metres):

- ``normal``: the top-surface normal (Eq. 10-11). The paper takes the PCA
  eigenvectors U of the object and picks the column n perpendicular to the
  object's upper surface. We pick it like this: the object's *upper points* are
  its up-facing points (outward normal within ``UP_FACING_DEG`` = 60 deg of the
  table normal: a top face, a leaning object's end face; not side walls or steep
  pyramid faces) that lie within ``TOP_BAND`` (1.5 cm) of the highest of them
  (the top face itself, not a lower face of the same segment or the upper rim of
  a side wall whose point normals blend over the edge); with at least
  ``MIN_UPPER_POINTS`` of them, n is the eigenvector of their covariance with
  the smallest eigenvalue (the plane normal of that surface). With fewer
  (pyramids, whose faces are all steep; a top hidden by another object) we fall
  back on the paper's reading with all the object's points: of the eigenvectors
  of their covariance, the one most aligned with the table normal (the upward
  face of the PCA box). Either way n is turned up (n_z >= 0). (A single view's
  L of top and front face tilts the all-points axes by 10-40 deg; the relation
  dataset's summary, ``models/relation_mlp/dataset.py``, reports how far n is
  from the simulated body's true top face.)
- ``mean_height``: h, the mean z of the object's points above the table (Eq. 12).
- ``rectangle``: the top-view minimum-area rectangle of the object's points
  (shapely's ``minimum_rotated_rectangle`` of the convex hull, as
  ``service.pipeline.objects.oriented_box`` does), the S_a / S_b of Eq. 13-14.

Overlap (Eq. 13-14): S_over = area(R_a ∩ R_b), gamma_a = S_over / S_a,
gamma_b = S_over / S_b.

Network input u (Sec. 4.2), the 10 float32 values of ``pair_features(a, b)``,
in this order: n_a (x, y, z), n_b (x, y, z), h_a, h_b, gamma_a, gamma_b.
The network (``models/relation_mlp``) outputs the probabilities of the classes
``RELATION_CLASSES`` = (UD, DU, LS, SL, NR) for the ordered pair (a, b):
UD = a supports b, DU = b supports a, LS = a leans against b, SL = b leans
against a, NR = no relation.

Prediction (``predict_relations``): every unordered pair {a, b} is asked in
both orders in ONE batched ``model.run`` call; the (b, a) answer is mapped back
to (a, b) by swapping UD<->DU and LS<->SL and the two are averaged, so the
answer does not depend on which object came first. Our addition, not the
paper's: a pair whose top-view rectangles are more than ``gate_distance`` apart
cannot touch and is NR without asking the network (the paper's u carries no
distance, so a tilted object far from everything would otherwise look like it
leans on something); the training set (``models/relation_mlp/dataset.py``)
keeps only the pairs inside the same gate, so the network sees the pairs it
will be asked about.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import numpy as np
from shapely.geometry import Polygon
from shapely.geometry.base import BaseGeometry

from service.core.results import Relation, RelationKind
from service.pipeline.objects import ObjectCloud, top_view_rectangle

if TYPE_CHECKING:  # the serving path loads models through service.runtime.onnx_model; no import needed here
    from service.runtime.onnx_model import OnnxModel

RELATION_CLASSES: tuple[str, ...] = ("UD", "DU", "LS", "SL", "NR")
# Class index of the same relation seen from the other object: UD<->DU, LS<->SL, NR.
SWAPPED = np.array([1, 0, 3, 2, 4])
FEATURE_NAMES: tuple[str, ...] = (
    "n_a_x",
    "n_a_y",
    "n_a_z",
    "n_b_x",
    "n_b_y",
    "n_b_z",
    "h_a",
    "h_b",
    "gamma_a",
    "gamma_b",
)
FEATURE_SIZE = len(FEATURE_NAMES)

UP_FACING_DEG = 60.0  # a point is on the upper surface when its normal is within this of up
MIN_UPPER_POINTS = 8
TOP_BAND = 0.015  # m below the highest up-facing point
GATE_DISTANCE = 0.02  # m, top-view rectangles further apart than this are NR without the network
_UP = np.array([0.0, 0.0, 1.0])


@dataclass(frozen=True)
class ObjectFeatures:
    """Sec. 4.1's spatial features of one object, table frame (z up, table z = 0), metres.

    ``normal``: unit top-surface normal, n_z >= 0. ``mean_height``: mean point z (Eq. 12).
    ``rectangle``: top-view minimum-area rectangle (a shapely Polygon; a degenerate
    one, from collinear points, has area 0). ``area``: its area, m^2.
    """

    id: int
    normal: np.ndarray
    mean_height: float
    rectangle: BaseGeometry
    upper_points: int = 0  # how many points the normal came from (0 = the all-points fallback)

    @property
    def area(self) -> float:
        return float(self.rectangle.area)


@dataclass(frozen=True)
class RelationEdge:
    """The relation of the ordered pair (a, b): ``kind`` in ``RELATION_CLASSES``
    (UD = a supports b, ...), ``probability`` that of ``kind``, ``probabilities``
    all five in ``RELATION_CLASSES`` order; ``gated``: NR by the distance gate,
    not asked."""

    a: int
    b: int
    kind: str
    probability: float
    probabilities: tuple[float, ...] = field(default=(0.0, 0.0, 0.0, 0.0, 1.0))
    gated: bool = False


def top_surface_normal(points: np.ndarray, normals: np.ndarray | None = None) -> tuple[np.ndarray, int]:
    """(unit normal with n_z >= 0, number of upper points used; 0 = all-points fallback).
    See the module docstring for how the eigenvector is chosen."""
    points = np.asarray(points, dtype=np.float64)
    if len(points) < 3:
        return _UP.copy(), 0
    if normals is not None and len(normals) == len(points):
        upper = points[np.asarray(normals)[:, 2] >= np.cos(np.radians(UP_FACING_DEG))]
        if len(upper):
            upper = upper[upper[:, 2] >= upper[:, 2].max() - TOP_BAND]
        if len(upper) >= MIN_UPPER_POINTS:
            _, vectors = np.linalg.eigh(np.cov(upper.T))
            n = vectors[:, 0]  # smallest eigenvalue: the plane normal
            return n * (1.0 if n[2] >= 0 else -1.0), len(upper)
    _, vectors = np.linalg.eigh(np.cov(points.T))
    n = vectors[:, int(np.argmax(np.abs(vectors[2])))]  # the PCA box face that faces up
    return n * (1.0 if n[2] >= 0 else -1.0), 0


def object_features(
    object_id: int, points: np.ndarray, normals: np.ndarray | None = None, rectangle: BaseGeometry | None = None
) -> ObjectFeatures:
    """Features of one object from its (N, 3) table-frame points and (N, 3) outward normals
    (``rectangle``: their ``top_view_rectangle``, when already known)."""
    points = np.asarray(points, dtype=np.float64)
    normal, upper = top_surface_normal(points, normals)
    return ObjectFeatures(
        id=int(object_id),
        normal=normal,
        mean_height=float(points[:, 2].mean()) if len(points) else 0.0,
        rectangle=rectangle if rectangle is not None else top_view_rectangle(points) if len(points) else Polygon(),
        upper_points=upper,
    )


def features_of(objects: Sequence[ObjectCloud]) -> list[ObjectFeatures]:
    """Features of the objects (their top-view rectangles as the objects cached them)."""
    return [object_features(o.id, o.points, o.normals, o.rectangle) for o in objects]


def overlap_degree(a: ObjectFeatures, b: ObjectFeatures) -> tuple[float, float]:
    """(gamma_a, gamma_b) = S_over / S_a, S_over / S_b (Eq. 13-14), 0 for a degenerate rectangle."""
    if a.area <= 0.0 or b.area <= 0.0:
        return 0.0, 0.0
    overlap = float(a.rectangle.intersection(b.rectangle).area)
    return overlap / a.area, overlap / b.area


def pair_features(a: ObjectFeatures, b: ObjectFeatures) -> np.ndarray:
    """The network input u for the ordered pair (a, b): (10,) float32 in ``FEATURE_NAMES`` order."""
    gamma_a, gamma_b = overlap_degree(a, b)
    return np.array([*a.normal, *b.normal, a.mean_height, b.mean_height, gamma_a, gamma_b], dtype=np.float32)


def rectangle_distance(a: ObjectFeatures, b: ObjectFeatures) -> float:
    """Top-view distance between the two rectangles, m (0 when they touch or overlap)."""
    return float(a.rectangle.distance(b.rectangle))


def candidate_pairs(
    features: Sequence[ObjectFeatures], gate_distance: float = GATE_DISTANCE
) -> tuple[list[tuple[int, int]], list[tuple[int, int]]]:
    """Index pairs i < j: (within the gate, gated out)."""
    inside: list[tuple[int, int]] = []
    outside: list[tuple[int, int]] = []
    for i in range(len(features)):
        for j in range(i + 1, len(features)):
            (inside if rectangle_distance(features[i], features[j]) <= gate_distance else outside).append((i, j))
    return inside, outside


def predict_relations(
    features: Sequence[ObjectFeatures], model: OnnxModel, gate_distance: float = GATE_DISTANCE
) -> list[RelationEdge]:
    """One ``RelationEdge`` per unordered pair (a before b in ``features`` order),
    both orders of every pair inside the gate in one ``model.run`` call, averaged
    (see the module docstring). ``model.run({"features": (B, 10)}) -> (B, 5)``
    probabilities in ``RELATION_CLASSES`` order."""
    inside, outside = candidate_pairs(features, gate_distance)
    edges = [RelationEdge(features[i].id, features[j].id, "NR", 1.0, gated=True) for i, j in outside]
    if inside:
        u = np.stack(
            [pair_features(features[i], features[j]) for i, j in inside]
            + [pair_features(features[j], features[i]) for i, j in inside]
        )
        p = np.asarray(model.run({"features": u}), dtype=np.float64)
        forward, backward = p[: len(inside)], p[len(inside) :]
        symmetric = 0.5 * (forward + backward[:, SWAPPED])
        for (i, j), probs in zip(inside, symmetric):
            k = int(np.argmax(probs))
            edges.append(
                RelationEdge(
                    features[i].id, features[j].id, RELATION_CLASSES[k], float(probs[k]), tuple(float(x) for x in probs)
                )
            )
    order = {f.id: n for n, f in enumerate(features)}
    return sorted(edges, key=lambda e: (order[e.a], order[e.b]))


# An edge's kind -> (the relation from a's view, from b's view); NR has none.
_VIEWS: dict[str, tuple[RelationKind, RelationKind]] = {
    "UD": ("supports", "supported_by"),
    "DU": ("supported_by", "supports"),
    "LS": ("leans_on", "leaned_on_by"),
    "SL": ("leaned_on_by", "leans_on"),
}


def relations_by_object(edges: Sequence[RelationEdge], min_probability: float = 0.5) -> dict[int, tuple[Relation, ...]]:
    """Per object id, its relations (``service.core.results.Relation``, from its own view)
    for the edges that are not NR and have at least ``min_probability``; objects
    with none are absent."""
    out: dict[int, list[Relation]] = {}
    for e in edges:
        if e.kind == "NR" or e.probability < min_probability:
            continue
        view_a, view_b = _VIEWS[e.kind]
        out.setdefault(e.a, []).append(Relation(other_id=e.b, kind=view_a, probability=e.probability))
        out.setdefault(e.b, []).append(Relation(other_id=e.a, kind=view_b, probability=e.probability))
    return {k: tuple(v) for k, v in out.items()}


__all__ = [
    "FEATURE_NAMES",
    "FEATURE_SIZE",
    "GATE_DISTANCE",
    "RELATION_CLASSES",
    "ObjectFeatures",
    "RelationEdge",
    "candidate_pairs",
    "features_of",
    "object_features",
    "overlap_degree",
    "pair_features",
    "predict_relations",
    "rectangle_distance",
    "relations_by_object",
    "top_surface_normal",
    "top_view_rectangle",
]
