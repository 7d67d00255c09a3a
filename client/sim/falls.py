"""Why an object fell: each object a pick knocked off the table (or dropped more than
2 cm) is put down to one cause, the first of these that holds:

``approach``
    it had already moved more than ``APPROACH_MOVED`` (5 mm) when the fingers began
    to close (or, with the floating gripper, it was touched at the pre-grasp, which
    ends the attempt as a ``collision``): the hand ran into it on the way in.
``merged_segment``
    the segment the grasp was planned on held at least ``SPLIT_MERGE_FRACTION`` (20 %) of the
    observed points of two or more bodies (the bench's merge criterion): the plan
    took two objects for one, so the order and the grasp were about the wrong shape.
``wrong_relation``
    in the settled scene before the pick (``relations_truth``) it rested on or leaned
    against the target, but the plan did not say so: no "supports" / "leaned_on_by"
    relation from the target's segment to the segment holding its points.
``order_ignored``
    the same support, which the plan did know of: the planner picked a support
    anyway (``score_first`` and ``random_order`` ignore the pick order).
``grasp``
    none of those: it went with the grasp itself (dragged or pushed while the target
    was closed on, lifted and carried).

Segment membership comes from the response's oriented boxes (``SceneObject.box``):
the bench has the service's segments only as boxes, not as per-point labels, so
"held by a segment" means "inside its box".
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from typing import Any, Literal

import numpy as np

from client.sim.ground_truth import SPLIT_MERGE_FRACTION
from client.sim.planners import HOLDS_UP, plan_object
from service.serving.formats import vec3

FallCause = Literal["approach", "merged_segment", "wrong_relation", "order_ignored", "grasp"]
FALL_CAUSES: tuple[FallCause, ...] = ("approach", "merged_segment", "wrong_relation", "order_ignored", "grasp")

APPROACH_MOVED = 0.005  # m; target_moved_mm uses the same bound in client/sim/README.md
# (target, other) classes of relations_truth.pair_relation where other rests on target
RESTS_ON_TARGET = ("UD", "SL")


def points_in_box(points: np.ndarray, box: Mapping[str, Any]) -> np.ndarray:
    """(N,) whether each point lies in a wire ``OrientedBox`` (centre, row-major rotation
    whose columns are the box axes, full extents)."""
    center = np.array(vec3(box["center"]))
    rotation = np.asarray(box["rotation"], dtype=np.float64).reshape(3, 3)
    half = np.array(vec3(box["extent"])) / 2
    local = (np.asarray(points, dtype=np.float64) - center) @ rotation
    return np.all(np.abs(local) <= half + 1e-9, axis=1)


def body_shares(
    points: np.ndarray, body_ids: np.ndarray, bodies: Sequence[int], box: Mapping[str, Any]
) -> dict[int, float]:
    """For each body, the share of its observed points inside ``box``."""
    inside = points_in_box(points, box)
    shares = {}
    for body in bodies:
        mine = body_ids == body
        shares[body] = float(inside[mine].mean()) if mine.any() else 0.0
    return shares


def segment_of_body(
    points: np.ndarray, body_ids: np.ndarray, body: int, objects: Sequence[Mapping[str, Any]]
) -> int | None:
    """The id of the plan's object whose box holds most of ``body``'s observed points (None: none holds any)."""
    mine = points[body_ids == body]
    if len(mine) == 0:
        return None
    counts = [(int(points_in_box(mine, o["box"]).sum()), int(o["id"])) for o in objects if "box" in o]
    best = max(counts, default=(0, -1))
    return best[1] if best[0] > 0 else None


def segments_covering(points: np.ndarray, body_ids: np.ndarray, body: int, objects: Sequence[Mapping[str, Any]]) -> int:
    """How many of the plan's objects hold ``SPLIT_MERGE_FRACTION`` or more of ``body``'s
    observed points in their boxes: 1 for a body segmented whole, 2 or more for one cut
    into pieces (the bench's split criterion), 0 for one no segment holds."""
    mine = points[body_ids == body]
    if len(mine) == 0:
        return 0
    return int(sum(points_in_box(mine, o["box"]).mean() >= SPLIT_MERGE_FRACTION for o in objects if "box" in o))


def is_merged(shares: Mapping[int, float]) -> bool:
    return sum(share >= SPLIT_MERGE_FRACTION for share in shares.values()) >= 2


def plan_says_rests_on(objects: Sequence[Mapping[str, Any]], target_segment: int, other_segment: int | None) -> bool:
    """Whether the plan's object ``target_segment`` has a relation saying ``other_segment`` rests on it."""
    target = plan_object(objects, target_segment)
    if other_segment is None or target is None:
        return False
    return any(
        r.get("kind") in HOLDS_UP and int(r.get("other_id", -1)) == other_segment for r in target.get("relations", [])
    )


def fall_cause(
    *,
    moved_before_close: float | None,
    merged: bool,
    rested_on_target: bool,
    plan_knew: bool,
) -> FallCause:
    """The first cause (module docstring) that holds for one fallen object."""
    if moved_before_close is not None and moved_before_close > APPROACH_MOVED:
        return "approach"
    if merged:
        return "merged_segment"
    if rested_on_target:
        return "order_ignored" if plan_knew else "wrong_relation"
    return "grasp"
