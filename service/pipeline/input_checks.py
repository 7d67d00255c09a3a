"""Warnings about input that looks wrong but did not stop the plan (``Plan.warnings``).

Each is a mistake that otherwise costs a user an afternoon: a cloud in millimetres
(graspd takes metres), a camera that sees no table, a workspace box in the wrong
frame, a camera pose that is the inverse of the one meant. They are checked on what
the pipeline already has (the filtered cloud, the counts, the support plane), so they
cost a few reductions over the filtered points.
"""

from __future__ import annotations

import numpy as np

from service.core.arrays import column_bounds, distances_from
from service.core.params import SegmentParams
from service.core.results import PlanWarning

MAX_SPAN = 20.0  # m: no table-top scene is this big; a cloud in millimetres is
MAX_MEDIAN_DEPTH = 5.0  # m from the camera: beyond any depth camera's useful range for grasping
MIN_PLANE_FRACTION = 0.10  # of the filtered points on the best plane: below this there is no table
MIN_WORKSPACE_FRACTION = 0.01  # of the finite points inside options.workspace


def input_warnings(
    filtered_points: np.ndarray,
    counts: dict[str, int],
    camera_cloud: np.ndarray | None,
    camera_table: np.ndarray | None,
    segment: SegmentParams,
) -> list[PlanWarning]:
    """The warnings for one plan: ``filtered_points`` (M, 3) in the cloud frame after crop
    and voxel grid; ``counts`` the segment stages' (``finite``, ``in_workspace``,
    ``downsampled``, ``plane_inliers``, ``after_outliers``, ``objects``); the camera
    position in the cloud and table frames when it is known; ``segment`` the plan's
    segmentation parameters."""
    found: list[PlanWarning] = []
    if len(filtered_points):
        lo, hi = column_bounds(filtered_points)
        span = float(np.max(hi - lo))
        if span > MAX_SPAN:
            found.append(
                PlanWarning(
                    "CLOUD_SPAN_OVER_20M",
                    f"the cloud spans {span:.1f} m (over {MAX_SPAN:g} m); graspd takes metres: is it in millimetres?",
                )
            )
        if camera_cloud is not None:
            depth = float(np.median(distances_from(filtered_points, camera_cloud)))
            if depth > MAX_MEDIAN_DEPTH:
                found.append(
                    PlanWarning(
                        "MEDIAN_DEPTH_OVER_5M",
                        f"the points' median distance from the camera is {depth:.1f} m (over {MAX_MEDIAN_DEPTH:g} m);"
                        " graspd takes metres: is it in millimetres, or is the camera pose off?",
                    )
                )
    finite, inside = counts.get("finite", 0), counts.get("in_workspace", 0)
    if finite and inside < MIN_WORKSPACE_FRACTION * finite:
        found.append(
            PlanWarning(
                "FEW_POINTS_IN_WORKSPACE",
                f"only {inside} of {finite} points ({100 * inside / finite:.2f}%) are inside options.workspace: "
                "is the box in the cloud's frame and in metres?",
            )
        )
    filtered, on_plane = counts.get("downsampled", 0), counts.get("plane_inliers", 0)
    if filtered and on_plane < MIN_PLANE_FRACTION * filtered:
        found.append(
            PlanWarning(
                "NO_SUPPORT_PLANE",
                f"the best plane holds only {on_plane} of {filtered} points ({100 * on_plane / filtered:.1f}%): "
                "is a table in view? Heights and the approach limit are measured from that plane",
            )
        )
    above, objects = counts.get("after_outliers", 0), counts.get("objects", 0)
    if above and not objects:
        # Algorithm 1's size filter drops what a 5 mm voxel grid keeps of an object a
        # centimetre or two tall; the robot should hear that rather than "no object"
        found.append(
            PlanWarning(
                "ONLY_SMALL_SEGMENTS",
                f"{above} points stand above the table but form no object: every segment had at most "
                f"options.segmentation.min_points ({segment.min_points}) points or a mean height over "
                f"max_mean_height ({segment.max_mean_height:g} m); lower min_points to plan on a small object",
            )
        )
    if camera_table is not None and camera_table[2] < 0:
        found.append(
            PlanWarning(
                "CAMERA_BELOW_TABLE",
                f"the camera pose puts the camera {-camera_table[2]:.3f} m below the support plane: "
                "is cloud.camera_pose T_frame_camera (the camera in the cloud frame), not its inverse?",
            )
        )
    return found


__all__ = ["input_warnings"]
