"""Wire options (as a plain nested mapping) -> ``PlanOptions``, shared by both transports.

``service.serving.wire`` and ``service.serving.rest.schema`` each turn their wire type
into the same mapping, keyed by the proto field names, holding only the fields
the client set; this module applies them over the defaults of
``service.core.params``. So "unset means default" and the defaults live in one place.

Mapping layout (= ``graspd.v1.PlanOptions``)::

    workspace: {lower: (x, y, z), upper: (x, y, z)}
    voxel_size, grasps_per_object, max_grasps, seed
    friction_grid: [mu...], metric_weights: [5 numbers]
    gripper: {preset: str, geometry: {min_width: ..., ...}}
    filter / segmentation / sampling / scoring / ordering: {<params field>: value}
    scorer: str
"""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping

import numpy as np

from service.core.errors import InvalidArgument
from service.core.gripper import DEFAULT_GRIPPER, GripperGeometry, gripper_preset
from service.core.params import (
    FilterParams,
    OrderParams,
    PlanOptions,
    SampleParams,
    ScoreParams,
    SegmentParams,
    Workspace,
)
from service.core.transform import Transform

# Wire sub-message -> (params dataclass, fields allowed there).
_SECTIONS: dict[str, tuple[type, tuple[str, ...]]] = {
    "filter": (FilterParams, ("outlier_radius", "outlier_mean_distance", "outlier_min_neighbors")),
    "segmentation": (SegmentParams, tuple(f.name for f in dataclasses.fields(SegmentParams))),
    "sampling": (SampleParams, tuple(f.name for f in dataclasses.fields(SampleParams))),
    "scoring": (ScoreParams, ("flatness_neighbors", "nms_distance", "nms_angle_deg")),
    "ordering": (OrderParams, tuple(f.name for f in dataclasses.fields(OrderParams))),
}
_GEOMETRY_FIELDS = tuple(f.name for f in dataclasses.fields(GripperGeometry))


def _vec3(value: Any, field: str) -> tuple[float, float, float]:
    if value is None:
        raise InvalidArgument(field, "required (x, y, z in m)")
    if isinstance(value, Mapping):
        value = (value.get("x", 0.0), value.get("y", 0.0), value.get("z", 0.0))
    values = tuple(float(v) for v in value)
    if len(values) != 3 or not np.isfinite(values).all():
        raise InvalidArgument(field, f"must be 3 finite numbers, got {list(values)}")
    return values  # type: ignore[return-value]


def camera_pose_from_wire(position: Any, orientation: Any, field: str = "cloud.camera_pose") -> Transform:
    """Pose (position (x, y, z), orientation (x, y, z, w) or None = identity) -> Transform T_frame_camera."""
    translation = np.asarray(_vec3(position if position is not None else (0.0, 0.0, 0.0), f"{field}.position"))
    if orientation is None:
        return Transform(translation=translation)
    if isinstance(orientation, Mapping):
        orientation = (
            orientation.get("x", 0.0),
            orientation.get("y", 0.0),
            orientation.get("z", 0.0),
            orientation.get("w", 0.0),
        )
    quat = np.asarray(orientation, dtype=float)
    norm = float(np.linalg.norm(quat)) if np.isfinite(quat).all() else float("nan")
    if quat.shape != (4,) or not np.isfinite(norm) or abs(norm - 1.0) > 1e-2:
        raise InvalidArgument(
            f"{field}.orientation", f"must be a unit quaternion (x, y, z, w), got {quat.tolist()} (norm {norm:.4g})"
        )
    return Transform.from_quat_xyzw(quat / norm, translation)


def _gripper(wire: Mapping[str, Any]) -> GripperGeometry:
    preset = wire.get("preset") or DEFAULT_GRIPPER
    try:
        base = gripper_preset(preset)
    except InvalidArgument as exc:
        raise InvalidArgument("options.gripper.preset", exc.message) from None
    geometry = dict(wire.get("geometry") or {})
    unknown = set(geometry) - set(_GEOMETRY_FIELDS)
    if unknown:
        raise InvalidArgument(
            f"options.gripper.geometry.{sorted(unknown)[0]}", f"unknown field; known: {list(_GEOMETRY_FIELDS)}"
        )
    if not geometry:
        return base
    geometry.setdefault("name", f"{base.name}+custom")
    gripper = dataclasses.replace(base, **{k: (v if k == "name" else float(v)) for k, v in geometry.items()})
    gripper.validate("options.gripper.geometry")
    return gripper


def plan_options_from_wire(
    options: Mapping[str, Any] | None,
    *,
    frame: str | None = None,
    camera_pose: Transform | None = None,
) -> PlanOptions:
    """Apply the set wire fields over the ``service.core.params`` defaults; then ``validate()``."""
    options = dict(options or {})
    known = {
        "workspace",
        "voxel_size",
        "gripper",
        "grasps_per_object",
        "max_grasps",
        "friction_grid",
        "metric_weights",
        "seed",
        "scorer",
        *_SECTIONS,
    }
    unknown = set(options) - known
    if unknown:
        raise InvalidArgument(f"options.{sorted(unknown)[0]}", f"unknown option; known: {sorted(known)}")

    sections: dict[str, Any] = {}
    for section, (params_type, allowed) in _SECTIONS.items():
        values = dict(options.get(section) or {})
        bad = set(values) - set(allowed)
        if bad:
            raise InvalidArgument(f"options.{section}.{sorted(bad)[0]}", f"unknown option; known: {list(allowed)}")
        sections[section] = values

    filter_values = sections["filter"]
    if options.get("workspace") is not None:
        workspace = options["workspace"]
        filter_values["workspace"] = Workspace(
            lower=_vec3(workspace.get("lower"), "options.workspace.lower"),
            upper=_vec3(workspace.get("upper"), "options.workspace.upper"),
        )
    if options.get("voxel_size") is not None:
        filter_values["voxel_size"] = float(options["voxel_size"])

    score_values = sections["scoring"]
    for wire_name, params_name in (("grasps_per_object", "grasps_per_object"), ("max_grasps", "max_grasps")):
        if options.get(wire_name) is not None:
            score_values[params_name] = int(options[wire_name])
    if options.get("friction_grid"):
        score_values["friction_grid"] = tuple(float(v) for v in options["friction_grid"])
    if options.get("metric_weights"):
        score_values["weights"] = tuple(float(v) for v in options["metric_weights"])
    if options.get("scorer") is not None:
        score_values["scorer"] = str(options["scorer"])

    order_values = sections["ordering"]
    if order_values.get("class_scores"):  # set classes override the defaults, the rest stay
        order_values["class_scores"] = {
            **OrderParams().class_scores,
            **{str(k): float(v) for k, v in dict(order_values["class_scores"]).items()},
        }
    else:
        order_values.pop("class_scores", None)

    kwargs: dict[str, Any] = {
        "filter": FilterParams(**filter_values),
        "segment": SegmentParams(**sections["segmentation"]),
        "sample": SampleParams(**sections["sampling"]),
        "score": ScoreParams(**score_values),
        "order": OrderParams(**order_values),
        "gripper": _gripper(options.get("gripper") or {}),
    }
    if frame:
        kwargs["frame"] = frame
    if camera_pose is not None:
        kwargs["camera_pose"] = camera_pose
    if options.get("seed") is not None:
        kwargs["seed"] = int(options["seed"])
    plan_options = PlanOptions(**kwargs)
    plan_options.validate()
    return plan_options
