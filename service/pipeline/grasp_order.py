"""Grasping order by security score: the stacked-objects paper, Sec. 4.3 (Eq. 19-28).

Pure: object ids, their relations, shape classes and sizes in; sets, scores and
an order out. Parameters (and the paper's defaults) in ``service.core.params.OrderParams``.

Sets (Eq. 20-23), from the relations that count (``service.pipeline.relations``: at least
``OrderParams.relation_min_probability``):

- Q_B: objects with any relation to another; Q_C = Q_A - Q_B, the *discrete* ones;
- Q_D, *top*: objects of Q_B that rest on another (``supported_by``) or lean
  against another (``leans_on``). (Eq. 22 writes this as Re(a, b) = UD or LS;
  with Sec. 4.2's definition "UD = O_A supports O_B" that would put the
  supporters on top, contradicting "the objects above other objects"; the
  pairing with LS = "O_A leans against O_B" shows that UD there means "a up,
  b down", which is what we implement.) An object in the middle of a tower
  (on one object, under another) is top by this rule;
- Q_E = Q_B - Q_D, *bottom*: related objects that rest on and lean on nothing.

Scores (Eq. 24-27): psi = RS_discrete / RS_top / RS_bottom by set (3 / 2 / 1),
phi = the class score (cube 0.1, cylinder 0.2, pyramid 0.3; "other" and
"unknown", i.e. no classifier, 0.2: ``OrderParams.class_scores``), omega = the
size score (small 0.03, medium 0.02, large 0.01) with the size class from the
object's largest extent (its gravity-aligned box's longest side, m): small up to
``small_max_extent`` (5 cm), medium up to ``medium_max_extent`` (10 cm), large
above (the paper gives no bins; these split the Baxter gripper's graspable
range at about its 5.8 cm opening); delta = psi + phi + omega.

Order (Eq. 28 plus a constraint): delta descending, but an object that holds
another up (``supports``) or is leaned on by another (``leaned_on_by``) never
comes before it: the order is a topological order of the "must wait for" graph
(Kahn's algorithm), taking at each step the highest delta among the objects
that wait for nothing left; equal deltas go to the smaller object id, so the
order is deterministic. (Eq. 28's strict order alone would let the middle of a
tower, whose psi equals the top's, go first when its class scores higher.)
Predicted relations can form a cycle (a on b on c on a); when every remaining
object waits for another, the least probable remaining constraint is dropped
(ties: the one named first in (waiting, blocker) id order), and it is recorded
in ``GraspOrder.broken``.

Declined objects (``service.pipeline.decline``: no grasps on purpose) are never
picked, so they are left out of the order, and so is every object that waits for
one, directly or through others: a support stays put while what rests on it
cannot be taken off. Their sets, scores and relations are still filled in
(``GraspOrder.left_out`` lists them).
"""

from __future__ import annotations

from collections.abc import Collection, Mapping, Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from service.core.params import OrderParams
from service.core.results import Relation, SceneObject, SecurityScore
from service.pipeline.relations import RelationEdge, relations_by_object
from service.pipeline.shape_classes import ShapeLabel

ORDER_SETS: tuple[str, ...] = ("discrete", "top", "bottom")
SIZE_CLASSES: tuple[str, ...] = ("small", "medium", "large")


@dataclass(frozen=True)
class GraspOrder:
    """Sets Q_C / Q_D / Q_E as frozensets of object ids, per object its set name,
    size class and ``SecurityScore``, the pick ``order`` (object ids, first pick
    first), the ``broken`` constraints (waiting, blocker) dropped to undo cycles and the
    objects ``left_out`` of the order (declined, or waiting for a declined one)."""

    discrete: frozenset[int]
    top: frozenset[int]
    bottom: frozenset[int]
    sets: dict[int, str]
    size_classes: dict[int, str]
    scores: dict[int, SecurityScore]
    order: tuple[int, ...]
    broken: tuple[tuple[int, int], ...] = field(default=())
    left_out: frozenset[int] = field(default=frozenset())

    def pick_index(self, object_id: int) -> int:
        """0 = picked first; -1 = not in the order."""
        return self.order.index(object_id) if object_id in self.order else -1


def size_class(largest_extent: float, params: OrderParams) -> str:
    """small / medium / large from the object's largest extent (m)."""
    if largest_extent <= params.small_max_extent:
        return "small"
    if largest_extent <= params.medium_max_extent:
        return "medium"
    return "large"


def size_score(size: str, params: OrderParams) -> float:
    return {"small": params.size_small, "medium": params.size_medium, "large": params.size_large}[size]


def waits_for(relations: Mapping[int, Sequence[Relation]]) -> dict[tuple[int, int], float]:
    """Constraints (waiting, blocker) -> probability: an object waits for the objects it
    supports and those leaning on it. Both ends' views of a relation give the same
    constraint; the larger probability is kept."""
    constraints: dict[tuple[int, int], float] = {}
    for obj, rels in relations.items():
        for r in rels:
            if r.kind in ("supports", "leaned_on_by"):
                key = (int(obj), int(r.other_id))
            elif r.kind in ("supported_by", "leans_on"):
                key = (int(r.other_id), int(obj))
            else:
                continue
            constraints[key] = max(constraints.get(key, 0.0), float(r.probability))
    return constraints


def plan_order(
    object_ids: Sequence[int],
    relations: Mapping[int, Sequence[Relation]],
    shape_classes: Mapping[int, str],
    largest_extents: Mapping[int, float],
    params: OrderParams | None = None,
    *,
    declined: Collection[int] = (),
) -> GraspOrder:
    """Sets, scores and pick order (see the module docstring). ``relations``: per object
    id, the relations that count, from that object's view (``Relation.kind`` in
    supports | supported_by | leans_on | leaned_on_by); relations to ids not in
    ``object_ids`` are ignored. ``shape_classes``: cube | cylinder | pyramid | other |
    unknown (missing = unknown). ``largest_extents``: m. ``declined``: ids never picked."""
    params = params if params is not None else OrderParams()
    ids = [int(i) for i in object_ids]
    present = set(ids)
    rels = {i: [r for r in relations.get(i, ()) if int(r.other_id) in present and int(r.other_id) != i] for i in ids}
    related = {i for i in ids if rels[i]} | {int(r.other_id) for i in ids for r in rels[i]}
    top = {i for i in related if any(r.kind in ("supported_by", "leans_on") for r in rels[i])}
    # the other end's view counts too (a relation may be listed on one side only)
    top |= {int(r.other_id) for i in ids for r in rels[i] if r.kind in ("supports", "leaned_on_by")}
    bottom = related - top
    discrete = present - related
    sets = {i: "discrete" if i in discrete else "top" if i in top else "bottom" for i in ids}
    psi_of = {"discrete": params.relation_discrete, "top": params.relation_top, "bottom": params.relation_bottom}
    sizes = {i: size_class(float(largest_extents.get(i, 0.0)), params) for i in ids}
    scores = {}
    for i in ids:
        psi, phi, omega = (
            psi_of[sets[i]],
            params.class_score(shape_classes.get(i, "unknown")),
            size_score(sizes[i], params),
        )
        scores[i] = SecurityScore(relation=psi, shape=phi, size=omega, total=psi + phi + omega)

    constraints = {k: p for k, p in waits_for(rels).items() if k[0] in present and k[1] in present}
    left_out = set(declined) & present
    while True:  # whatever waits for a left-out object is left out too
        waiting = {w for w, b in constraints if b in left_out} - left_out
        if not waiting:
            break
        left_out |= waiting
    remaining, order, broken = present - left_out, [], []
    while remaining:
        free = [i for i in remaining if not any(w == i and b in remaining for w, b in constraints)]
        if not free:  # a cycle among the remaining: drop its least probable constraint
            live = sorted((p, k) for k, p in constraints.items() if k[0] in remaining and k[1] in remaining)
            _, weakest = live[0]
            del constraints[weakest]
            broken.append(weakest)
            continue
        best = min(free, key=lambda i: (-round(scores[i].total, 9), i))  # round: sums of the same scores tie exactly
        order.append(best)
        remaining.remove(best)
    return GraspOrder(
        discrete=frozenset(discrete),
        top=frozenset(top),
        bottom=frozenset(bottom),
        sets=sets,
        size_classes=sizes,
        scores=scores,
        order=tuple(order),
        broken=tuple(broken),
        left_out=frozenset(left_out),
    )


def order_scene(
    objects: Sequence[SceneObject],
    shapes: Sequence[ShapeLabel],
    edges: Sequence[RelationEdge] | None,
    params: OrderParams | None = None,
    *,
    declined: Collection[int] = (),
) -> tuple[tuple[SceneObject, ...], tuple[int, ...]]:
    """The pipeline's classify / relate / order results written into its
    ``SceneObject`` s: ``shapes`` one label per object in order (empty = no
    classifier: class "unknown", scored as ``OrderParams.class_scores["unknown"]``);
    ``edges`` from ``predict_relations`` (None = no relation model: relations are
    unknown, so nothing is ordered, security stays None and pick_order -1, because
    an order that cannot see the stacking is not one a robot should follow).
    Size classes are always filled. ``declined``: object ids never to pick (see the module
    docstring). Returns (objects, pick order as object ids)."""
    params = params if params is not None else OrderParams()
    out = []
    for k, obj in enumerate(objects):
        label = shapes[k] if k < len(shapes) else None
        obj = replace(obj, size_class=size_class(float(np.max(obj.box.extent)), params))
        if label is not None:
            obj = replace(
                obj,
                shape_class=label.shape_class,
                shape_confidence=label.confidence,
                shape_probabilities=dict(label.probabilities),
            )
        out.append(obj)
    if edges is None:
        return tuple(out), ()
    relations = relations_by_object(edges, params.relation_min_probability)
    order = plan_order(
        [o.id for o in out],
        relations,
        {o.id: o.shape_class for o in out},
        {o.id: float(np.max(o.box.extent)) for o in out},
        params,
        declined=declined,
    )
    out = [
        replace(
            o,
            relations=relations.get(o.id, ()),
            order_set=order.sets[o.id],
            security=order.scores[o.id],
            pick_order=order.pick_index(o.id),
        )
        for o in out
    ]
    return tuple(out), order.order


__all__ = [
    "ORDER_SETS",
    "SIZE_CLASSES",
    "GraspOrder",
    "order_scene",
    "plan_order",
    "size_class",
    "size_score",
    "waits_for",
]
