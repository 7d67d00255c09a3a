"""A plan's grasps in the formats robot code reads: graspnetAPI's array and ``moveit_msgs/Grasp``.

Both take the plain ``PlanResponse`` dict the clients return (``client.graspd_client``,
``client.planning``: proto field names, metres, the grasp frame x = approach,
y = closing, z = x × y, origin at the centre between the fingertips).

- ``to_graspnet_array``: the (N, 17) ``GraspGroup`` array, with the same code the
  server runs for ``POST /v1/plan?format=graspnet`` (``service.serving.formats``
  documents the layout and why each column is what it is), so the two are equal.
- ``to_moveit_grasps``: one dict per grasp shaped like ``moveit_msgs/Grasp``, ready to
  fill the message field by field (or to hand to rosbridge / ``rosidl_runtime_py``'s
  ``set_message_fields``); nothing here imports ROS.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from service.core.gripper import DEFAULT_GRIPPER, PRESETS, GripperGeometry
from service.core.transform import Transform
from service.serving.formats import GraspPoses, graspnet_from_response

# The geometry fields a request's ``options.gripper.geometry`` may override (GripperGeometry's, less the name).
GEOMETRY_FIELDS = tuple(f.name for f in dataclasses.fields(GripperGeometry) if f.name != "name")
# A straight approach or retreat of at least this share of the desired distance is still worth trying;
# MoveIt's pick-and-place tutorial asks for 0.095 of 0.115 m.
MIN_DISTANCE_FRACTION = 0.5
# Time the hand is given to reach a posture, s (JointTrajectoryPoint.time_from_start).
POSTURE_TIME_S = 0.5
# Two prismatic fingers, each moving half the opening (the Panda hand's convention); pass your hand's names.
DEFAULT_FINGER_JOINTS = ("finger_joint_1", "finger_joint_2")


def plan_gripper(response: Mapping[str, Any], options: Mapping[str, Any] | None = None) -> GripperGeometry:
    """The gripper geometry a plan used, as far as the client can know it.

    The response's ``gripper`` (same fields as the proto's ``GripperGeometry``) when
    the server reports one; else the request's ``options.gripper`` (its preset, then
    its ``geometry`` overrides, as the server builds it); else the server's default
    preset. A bad preset or override raises ``ValueError`` naming the field.
    """
    reported = response.get("gripper")
    if isinstance(reported, Mapping) and reported:
        return _with_overrides(PRESETS[DEFAULT_GRIPPER], reported, "gripper")
    requested = (options or {}).get("gripper") or {}
    preset = requested.get("preset") or DEFAULT_GRIPPER
    if preset not in PRESETS:
        raise ValueError(f"options.gripper.preset: unknown gripper {preset!r}; known: {sorted(PRESETS)}")
    return _with_overrides(PRESETS[preset], requested.get("geometry") or {}, "options.gripper.geometry")


def _with_overrides(base: GripperGeometry, values: Mapping[str, Any], field: str) -> GripperGeometry:
    overrides: dict[str, Any] = {}
    for key, value in values.items():
        if key == "name":
            overrides["name"] = str(value)
        elif key in GEOMETRY_FIELDS:
            overrides[key] = float(value)
        else:
            raise ValueError(f"{field}.{key}: not a gripper geometry field; known: {', '.join(GEOMETRY_FIELDS)}")
    if overrides and "name" not in overrides:
        overrides["name"] = f"{base.name}+custom"
    return dataclasses.replace(base, **overrides)


def to_graspnet_array(response: Mapping[str, Any], gripper: GripperGeometry | None = None) -> np.ndarray:
    """The plan's grasps as graspnetAPI's (N, 17) float64 ``GraspGroup`` array, in the plan's order.

    ``GraspGroup(to_graspnet_array(plan))`` loads it. ``height`` is the gripper's
    finger breadth: ``gripper`` when given, else ``plan_gripper(response)`` (the
    default preset unless the response names one); pass the geometry you planned
    with to match the server's ``format=graspnet`` array for a custom gripper.
    """
    geometry = gripper if gripper is not None else plan_gripper(response)
    return graspnet_from_response(response, height=geometry.finger_breadth)


def _as_transform(T: Transform | np.ndarray | None) -> Transform:
    if T is None:
        return Transform.identity()
    if isinstance(T, Transform):
        return T
    matrix = np.asarray(T, dtype=np.float64)
    if matrix.shape != (4, 4):
        raise ValueError(f"T_grasp_eef: expected a Transform or a 4x4 matrix, got shape {matrix.shape}")
    return Transform.from_matrix(matrix)


def _header(frame_id: str) -> dict[str, Any]:
    return {"frame_id": frame_id}


def _vector3_stamped(frame_id: str, vector: np.ndarray) -> dict[str, Any]:
    x, y, z = (float(v) for v in vector)
    return {"header": _header(frame_id), "vector": {"x": x, "y": y, "z": z}}


def _gripper_translation(frame_id: str, direction: np.ndarray, distance: float) -> dict[str, Any]:
    return {
        "direction": _vector3_stamped(frame_id, direction),
        "desired_distance": float(distance),
        "min_distance": float(distance * MIN_DISTANCE_FRACTION),
    }


def _posture(frame_id: str, joint_names: Sequence[str], opening: float, effort: float) -> dict[str, Any]:
    """A one-point ``trajectory_msgs/JointTrajectory``: the fingers at ``opening`` (m) in total.

    Each of the ``joint_names`` gets an equal share of the opening (two fingers: half
    each; one joint: the whole width). ``time_from_start`` uses ROS 2's field names.
    """
    seconds = int(POSTURE_TIME_S)
    point = {
        "positions": [float(opening) / len(joint_names)] * len(joint_names),
        "velocities": [],
        "accelerations": [],
        "effort": [float(effort)] * len(joint_names) if effort > 0 else [],
        "time_from_start": {"sec": seconds, "nanosec": int(round((POSTURE_TIME_S - seconds) * 1e9))},
    }
    return {"header": _header(frame_id), "joint_names": list(joint_names), "points": [point]}


def _pose(T: Transform) -> dict[str, Any]:
    x, y, z = (float(v) for v in T.translation)
    qx, qy, qz, qw = (float(v) for v in T.quat_xyzw())
    return {"position": {"x": x, "y": y, "z": z}, "orientation": {"x": qx, "y": qy, "z": qz, "w": qw}}


def _up(response: Mapping[str, Any]) -> np.ndarray | None:
    """The support plane's unit normal (it points up, away from the table), or None without a plane."""
    plane = response.get("support_plane") or {}
    normal = np.array([float(plane.get(k, 0.0)) for k in "abc"])
    norm = float(np.linalg.norm(normal))
    return normal / norm if norm > 1e-9 else None


def _grasp_quality(grasp: Mapping[str, Any], calibrated: bool) -> float:
    """MoveIt asks for "the estimated probability of success ... or some other measure": ``p_success``
    when the server estimated one, else the ranking ``score``."""
    return float(grasp.get("p_success", 0.0) if calibrated else grasp.get("score", 0.0))


def to_moveit_grasps(
    response: Mapping[str, Any],
    frame_id: str | None = None,
    T_grasp_eef: Transform | np.ndarray | None = None,
    approach_distance: float = 0.10,
    retreat_distance: float = 0.10,
    *,
    joint_names: Sequence[str] = DEFAULT_FINGER_JOINTS,
    gripper: GripperGeometry | None = None,
    max_contact_force: float = 0.0,
    allowed_touch_objects: Sequence[str] = (),
) -> list[dict[str, Any]]:
    """The plan's grasps as ``moveit_msgs/Grasp``-shaped dicts, best first.

    - ``id``: ``"grasp_<rank>_object_<object id>"``.
    - ``grasp_pose`` (``geometry_msgs/PoseStamped``): MoveIt wants the pose of the
      end-effector's parent link, not of the fingertips, so it is T_frame_grasp *
      ``T_grasp_eef`` (the parent link in the grasp frame, a ``Transform`` or 4x4; None =
      the grasp frame itself). ``frame_id``: the plan's frame unless given (the poses are
      not transformed: name the frame the cloud was in, as TF knows it).
    - ``pre_grasp_approach``: along the grasp's approach axis (x), in the plan's frame,
      ``approach_distance`` m, as the planner checked the palm coming in along it.
    - ``post_grasp_retreat``: straight up off the support plane (its normal) for
      ``retreat_distance`` m, lifting the object clear of the table as MoveIt's pick
      tutorial does; back along the approach when the plan found no plane.
      ``post_place_retreat``: back along the approach, away from the released object.
    - ``pre_grasp_posture``: the fingers open to the grasp's ``width``, the opening the
      collision check passed (wider might hit a neighbour). ``grasp_posture``: closed to
      the gripper's ``min_width`` so the object stops the fingers, with ``effort`` =
      ``max_contact_force`` when it is positive. ``joint_names``: the hand's finger
      joints, each given an equal share of the opening (see ``_posture``); ``gripper``:
      the geometry planned with (``plan_gripper`` by default).
    - ``grasp_quality``: ``p_success`` when the server estimated it (``versions`` names
      a success calibration or model), else ``score``.
    - ``max_contact_force`` (<= 0 disables) and ``allowed_touch_objects`` are copied in.
    """
    if not joint_names:
        raise ValueError("joint_names: the hand needs at least one finger joint")
    if approach_distance <= 0 or retreat_distance <= 0:
        raise ValueError(
            f"approach_distance / retreat_distance: must be > 0 m, got {approach_distance}, {retreat_distance}"
        )
    frame = frame_id or str(response.get("frame") or "base")
    geometry = gripper if gripper is not None else plan_gripper(response)
    T_eef = _as_transform(T_grasp_eef)
    versions = response.get("versions") or {}
    calibrated = "grasp_success" in versions or "success_model" in versions
    up = _up(response)
    poses = GraspPoses.from_response(response)
    grasps: list[dict[str, Any]] = []
    for rank, grasp in enumerate(response.get("grasps") or []):
        T_frame_grasp = Transform.from_matrix(_matrix(poses.rotation[rank], poses.position[rank]))
        approach = poses.approach[rank]
        retreat = up if up is not None else -approach
        grasps.append(
            {
                "id": f"grasp_{rank}_object_{int(poses.object_id[rank])}",
                "pre_grasp_posture": _posture(frame, joint_names, float(poses.width[rank]), 0.0),
                "grasp_posture": _posture(frame, joint_names, geometry.min_width, max_contact_force),
                "grasp_pose": {"header": _header(frame), "pose": _pose(T_frame_grasp * T_eef)},
                "grasp_quality": _grasp_quality(grasp, calibrated),
                "pre_grasp_approach": _gripper_translation(frame, approach, approach_distance),
                "post_grasp_retreat": _gripper_translation(frame, retreat, retreat_distance),
                "post_place_retreat": _gripper_translation(frame, -approach, retreat_distance),
                "max_contact_force": float(max_contact_force),
                "allowed_touch_objects": list(allowed_touch_objects),
            }
        )
    return grasps


def _matrix(rotation: np.ndarray, position: np.ndarray) -> np.ndarray:
    matrix = np.eye(4)
    matrix[:3, :3] = rotation
    matrix[:3, 3] = position
    return matrix


__all__ = ["plan_gripper", "to_graspnet_array", "to_moveit_grasps"]
