"""Stage target: which object a request's ``Target`` selects (``PlanOptions.target``).

Resolved right after segmentation, so an unknown object id or a point on no object is
the request's error before anything is sampled. A point (or a pixel of a depth
image, deprojected by the wire) selects the object with an
observed point nearest it, when that is within ``max_distance``: the point a user
clicked on a depth view lies on the object's visible surface, a detector's 3-D hit
near it, and nearest-surface is what both mean. The plan then samples and scores that
object only; every object is still an obstacle (``service.pipeline.sampling``).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from scipy.spatial import cKDTree

from service.core.errors import InvalidArgument
from service.core.params import Target
from service.core.transform import Transform
from service.pipeline.objects import ObjectCloud


def _ids_text(objects: Sequence[ObjectCloud]) -> str:
    return f"objects {[obj.id for obj in objects]}" if objects else "no objects"


def resolve_target(target: Target, objects: Sequence[ObjectCloud], T_table_cloud: Transform) -> int:
    """The id of the object ``target`` selects among ``objects`` (points in the table frame
    that ``T_table_cloud`` maps the cloud into); ``InvalidArgument`` naming the target
    field when it selects none."""
    if target.object_id is not None:
        if target.object_id not in {obj.id for obj in objects}:
            raise InvalidArgument(
                "target.object_id",
                f"no object {target.object_id} in this plan ({_ids_text(objects)}); ids are those of a plan "
                "of the same cloud with the same options and seed",
            )
        return int(target.object_id)
    if target.mask_points is not None:
        return _mask_target(target, objects, T_table_cloud)
    assert target.point is not None  # Target.validate: exactly one of the three
    point = T_table_cloud.apply(np.asarray(target.point, dtype=float))
    nearest = [float(np.min(np.linalg.norm(obj.points - point, axis=1))) for obj in objects]
    if not nearest or min(nearest) > target.max_distance:
        closest = (
            f"; the nearest is object {objects[int(np.argmin(nearest))].id} at {min(nearest):.3f} m" if nearest else ""
        )
        raise InvalidArgument(
            "target.point",
            f"no object within {target.max_distance:g} m of {[round(float(v), 4) for v in target.point]}"
            f" ({_ids_text(objects)}{closest})",
        )
    return int(objects[int(np.argmin(nearest))].id)


def _mask_target(target: Target, objects: Sequence[ObjectCloud], T_table_cloud: Transform) -> int:
    """The object holding the most mask points within ``max_distance`` (a detector's mask
    spills onto the table and neighbours at its edges, so the majority decides)."""
    assert target.mask_points is not None
    masked = T_table_cloud.apply(np.asarray(target.mask_points, dtype=float))
    held = [
        int(np.isfinite(cKDTree(obj.points).query(masked, distance_upper_bound=target.max_distance)[0]).sum())
        for obj in objects
    ]
    if not held or max(held) == 0:
        raise InvalidArgument(
            "target.mask",
            f"none of its {len(masked)} points is within {target.max_distance:g} m of an object ({_ids_text(objects)})",
        )
    return int(objects[int(np.argmax(held))].id)


__all__ = ["resolve_target"]
