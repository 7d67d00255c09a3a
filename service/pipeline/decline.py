"""Stage decline: the objects a plan gives no grasps, and why.

Executing the best grasp on an object is not always better than not trying: on
objects wider than the opening, and where even the best grasp is unlikely to
hold, the robot should be told "not this one" (``DeclineParams``). Two declines
and one finding, each with a reason in words (``SceneObject.declined``) and a code
(``SceneObject.decline_code``):

- ``WIDER_THAN_OPENING``: the object's narrowest width, the smallest side of the
  gravity-aligned box of the cloud grasps are sampled on (the observed points plus
  the inferred hidden sides, ``service.pipeline.completion``, so it reaches down to
  what the object stands on), is more than the gripper's ``max_width``: no
  direction fits between the fingers. Checked before scoring, so its candidates
  cost nothing and leave room in ``max_grasps`` for the others.
- ``BELOW_MIN_P_SUCCESS``: the best grasp the scorer kept has a p_success below
  ``min_p_success``: the executed-success model's under the "success" scorer
  (``service.pipeline.success_features``), the calibrated score's under the others
  (``service.runtime.success``). Checked before
  the per-object and overall top-k, so the others fill the freed places.
- ``NO_CANDIDATE`` (not a decline): no collision-free candidate at all, or none
  the scorer kept.
- ``OUT_OF_REACH`` (not a decline either): the sampler found grasp frames or
  collision-free grasps on it, but none inside the request's reach limit (the
  approach cone and reachable box of ``SampleParams``): the robot should move, or
  widen the limit, rather than wait for a better view.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np

from service.core.errors import InvalidArgument
from service.core.grasp import GraspBatch
from service.core.gripper import GripperGeometry
from service.core.params import DeclineParams
from service.core.results import DeclineCode
from service.pipeline.objects import ObjectCloud
from service.runtime.success import SuccessCalibration


@dataclass(frozen=True)
class Decline:
    code: DeclineCode
    reason: str


def _apart(a: float, b: float, decimals: int) -> tuple[str, str]:
    """``a`` and ``b`` with ``decimals`` places, or more (up to 4) where those would print them equal."""
    while decimals < 4 and f"{a:.{decimals}f}" == f"{b:.{decimals}f}":
        decimals += 1
    return f"{a:.{decimals}f}", f"{b:.{decimals}f}"


def narrowest_width(obj: ObjectCloud) -> float:
    """The smallest side of the object's gravity-aligned box, m."""
    return float(np.min(obj.box.extent))


def decline_wide(objects: Sequence[ObjectCloud], gripper: GripperGeometry) -> dict[int, Decline]:
    """object id -> its decline, for the objects (as grasps are sampled on them) whose
    narrowest width is more than the gripper's opening."""
    declines = {}
    for obj in objects:
        narrowest = narrowest_width(obj)
        if narrowest > gripper.max_width:
            width, opening = _apart(100 * narrowest, 100 * gripper.max_width, 1)
            declines[obj.id] = Decline(
                "WIDER_THAN_OPENING", f"wider than the gripper opening ({width} cm narrowest vs {opening} cm)"
            )
    return declines


def min_p_success_for(
    params: DeclineParams, calibration: SuccessCalibration | None, scorer: str, success_default: float | None = None
) -> float:
    """The threshold a plan applies: the request's, else the default of what gives its grasps
    p_success: the success model's (``success_default``, its card's) under the "success"
    scorer, which ranks by it; the calibration's otherwise; 0 (off) where no calibration
    maps ``scorer``. A request that sets one above 0 there is refused."""
    if scorer == "success" and success_default is not None:
        return success_default if params.min_p_success is None else float(params.min_p_success)
    if calibration is None or not calibration.covers(scorer):
        if params.min_p_success is not None and params.min_p_success > 0:
            if calibration is None:
                why = "no success calibration is loaded on this server, so grasps have no p_success"
            else:
                why = (
                    f"the success calibration {calibration.name}/{calibration.version} has no map for scorer "
                    f"{scorer!r} (it has {sorted(calibration.maps)}), so these grasps have no p_success"
                )
            raise InvalidArgument("decline.min_p_success", f"{why}; leave it unset or 0")
        return 0.0
    return calibration.default_min_p_success if params.min_p_success is None else float(params.min_p_success)


def decline_after_scoring(
    scored: GraspBatch,
    keep: np.ndarray,
    object_ids: Sequence[int],
    min_p_success: float,
    scorer: str,
    out_of_reach: Mapping[int, str] | None = None,
) -> tuple[np.ndarray, dict[int, Decline]]:
    """The scorer's ``keep`` less the grasps of declined objects, and object id -> decline
    (or ``NO_CANDIDATE`` / ``OUT_OF_REACH``) for ``object_ids`` (the objects not declined
    before scoring). ``scored``: every candidate, its p_success column filled when
    ``min_p_success`` > 0. ``out_of_reach``: object id -> why the sampler's reach limit
    left it none (``service.pipeline.sampling.SampledGrasps``)."""
    ids, keep = scored.object_ids, np.asarray(keep, dtype=bool)
    out_of_reach = out_of_reach or {}
    declines: dict[int, Decline] = {}
    for object_id in object_ids:
        mine = ids == object_id
        candidates = int(mine.sum())
        if candidates == 0 and object_id in out_of_reach:
            declines[object_id] = Decline("OUT_OF_REACH", f"out of reach: {out_of_reach[object_id]}")
            continue
        if candidates == 0:
            declines[object_id] = Decline("NO_CANDIDATE", "no collision-free grasp found")
            continue
        kept = mine & keep
        if not kept.any():
            test = "has observed points between its fingers" if scorer == "learned" else "is force closure"
            declines[object_id] = Decline("NO_CANDIDATE", f"none of its {candidates} collision-free candidates {test}")
            continue
        best = float(scored.p_success[kept].max())
        if best < min_p_success:
            shown, threshold = _apart(best, min_p_success, 2)
            declines[object_id] = Decline("BELOW_MIN_P_SUCCESS", f"best p_success {shown} < min_p_success {threshold}")
            keep = keep & ~mine
    return keep, declines


__all__ = ["Decline", "decline_after_scoring", "decline_wide", "min_p_success_for", "narrowest_width"]
