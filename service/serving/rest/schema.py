"""pydantic <-> domain for the REST API. The models mirror ``graspd.v1`` field for field.

Request JSON (``POST /v1/plan``, ``Content-Type: application/json``)::

    {"cloud": {"points": "<base64 of 3*N little-endian float32>" | [[x, y, z], ...],
               "rgb": "<base64 of 3*N uint8>", "frame": "base",
               "camera_pose": {"position": {"x": 0, "y": 0, "z": 1},
                               "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}},
     "options": {"voxel_size": 0.005, "gripper": {"preset": "baxter_electric"}, ...}}

Every option is optional; unset means the default in ``service/core/params.py``.
Units are metres, quaternions (x, y, z, w); see ``proto/graspd/v1/graspd.proto``.
"""

from __future__ import annotations

import base64
import binascii
from typing import Any

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError
from scipy.spatial.transform import Rotation

from service.core import params
from service.core.cloud_io import points_from_bytes, points_from_list, rgb_from_bytes
from service.core.errors import InvalidArgument
from service.core.params import METRIC_NAMES
from service.core.results import Plan
from service.serving.wire_options import camera_pose_from_wire, plan_options_from_wire


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


# Shared value types ----------------------------------------------------------------
class Vec3(BaseModel):
    x: float = 0.0
    y: float = 0.0
    z: float = 0.0


class Quaternion(BaseModel):
    """Unit quaternion, (x, y, z, w) order."""

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 0.0


class Pose(_Request):
    """T_a_b: frame b's origin and axes in frame a."""

    position: Vec3 | None = None
    orientation: Quaternion | None = Field(None, description="(x, y, z, w); unset = identity")


# Request ---------------------------------------------------------------------------
class PointCloud(_Request):
    points: str | list[list[float]] = Field(
        ...,
        description="base64 of 3*N little-endian float32 (x, y, z) in metres, or (small clouds only) "
        "a nested list [[x, y, z], ...] of at most the server's max_list_points (default 10000) points",
    )
    rgb: str | None = Field(None, description="base64 of 3*N uint8 (r, g, b)")
    frame: str | None = Field(None, description='the cloud frame, e.g. "base" or "camera"; unset = "base"')
    camera_pose: Pose | None = Field(None, description="T_frame_camera: the camera in the cloud frame")


class Workspace(_Request):
    lower: Vec3
    upper: Vec3


class GripperGeometry(_Request):
    """Every field optional; set ones override the preset's (metres, grasp frame)."""

    name: str | None = None
    min_width: float | None = None
    max_width: float | None = None
    finger_length: float | None = None
    finger_thickness: float | None = None
    finger_breadth: float | None = None
    palm_depth: float | None = None
    palm_span: float | None = None
    palm_breadth: float | None = None
    pad_length: float | None = None


class Gripper(_Request):
    preset: str | None = Field(None, description='named preset; unset = "baxter_electric"')
    geometry: GripperGeometry | None = None


class FilterOptions(_Request):
    outlier_radius: float | None = None
    outlier_mean_distance: float | None = None
    outlier_min_neighbors: int | None = None


class SegmentationOptions(_Request):
    method: str | None = Field(None, description='"convexity" (default) or "dbscan"')
    plane_distance: float | None = None
    plane_iterations: int | None = None
    min_height: float | None = None
    patch_size: float | None = None
    normal_radius: float | None = None
    concavity_tolerance_deg: float | None = None
    adjacency_distance: float | None = None
    dbscan_eps: float | None = None
    dbscan_min_points: int | None = None
    min_points: int | None = None
    max_mean_height: float | None = None
    step_tolerance: float | None = None


class SamplingOptions(_Request):
    seeds_per_object: int | None = None
    orientations: int | None = None
    max_approach_angle_deg: float | None = None
    contact_depth: float | None = None
    width_margin: float | None = None
    complete_hidden_sides: bool | None = None


class ScoringOptions(_Request):
    flatness_neighbors: int | None = None
    nms_distance: float | None = None
    nms_angle_deg: float | None = None


class OrderingOptions(_Request):
    """The security score delta = psi + phi + omega (stacked-objects paper, Sec. 4.3)."""

    relation_discrete: float | None = Field(None, description="psi of an object in no relation (Q_C); default 3")
    relation_top: float | None = Field(None, description="psi of an object on / leaning on another (Q_D); default 2")
    relation_bottom: float | None = Field(None, description="psi of the others in a relation (Q_E); default 1")
    class_scores: dict[str, float] | None = Field(
        None,
        description="phi by shape class; default cube 0.1, cylinder 0.2, pyramid 0.3, other 0.2, unknown 0.2; set keys override those only",
    )
    size_small: float | None = Field(None, description="omega of a small object; default 0.03")
    size_medium: float | None = Field(None, description="default 0.02")
    size_large: float | None = Field(None, description="default 0.01")
    small_max_extent: float | None = Field(None, description="largest box side of a small object, m; default 0.05")
    medium_max_extent: float | None = Field(None, description="largest box side of a medium object, m; default 0.10")
    relation_min_probability: float | None = Field(
        None, description="a relation counts from this probability; default 0.5"
    )


class PlanOptions(_Request):
    """All optional; unset = the defaults in service/core/params.py."""

    workspace: Workspace | None = Field(None, description="passthrough box in the cloud frame; unset = no crop")
    voxel_size: float | None = Field(None, description="voxel-grid edge, m (0 = none); default 0.005")
    gripper: Gripper | None = None
    grasps_per_object: int | None = Field(None, description="default 5")
    max_grasps: int | None = Field(None, description="in total, default 20")
    friction_grid: list[float] | None = Field(None, description="strictly increasing mu values; default 0.1 .. 1.0")
    metric_weights: list[float] | None = Field(
        None, description=f"5 weights in the order {', '.join(METRIC_NAMES)}; default 0.7, 0.05, 0.1, 0.05, 0.1"
    )
    seed: int | None = Field(None, description="default 0")
    filter: FilterOptions | None = None
    segmentation: SegmentationOptions | None = None
    sampling: SamplingOptions | None = None
    scoring: ScoringOptions | None = None
    scorer: str | None = Field(
        None,
        description='"analytic" (default), "learned" or "combined"; the learned ones need the server\'s grasp-quality model',
    )
    ordering: OrderingOptions | None = None


class PlanRequest(_Request):
    cloud: PointCloud
    options: PlanOptions | None = None


# Response --------------------------------------------------------------------------
class OrientedBox(BaseModel):
    center: Vec3
    orientation: Quaternion
    rotation: list[float] = Field(description="row-major 3x3; columns = box axes")
    extent: Vec3


class Relation(BaseModel):
    other_id: int
    kind: str = Field(
        description='"supports", "supported_by", "leans_on" or "leaned_on_by", from the owning object\'s view'
    )
    probability: float


class SecurityScore(BaseModel):
    relation: float = Field(description="psi")
    shape: float = Field(description="phi")
    size: float = Field(description="omega")
    total: float = Field(description="delta = psi + phi + omega")


class SceneObject(BaseModel):
    id: int
    point_count: int
    centroid: Vec3
    box: OrientedBox
    support_height: float
    top_height: float
    shape_class: str = Field(description='"cube", "cylinder", "pyramid", "other"; "unknown" without a shape classifier')
    shape_confidence: float
    shape_probabilities: dict[str, float]
    size_class: str = Field(description='"small", "medium", "large"')
    relations: list[Relation]
    order_set: str = Field(description='"discrete" (Q_C), "top" (Q_D) or "bottom" (Q_E)')
    security: SecurityScore | None = Field(None, description="absent until the order stage ran")
    pick_order: int = Field(description="0 = pick first; -1 = not ordered")


class Plane(BaseModel):
    """a x + b y + c z + d = 0 in the cloud frame, (a, b, c) unit normal pointing up."""

    a: float
    b: float
    c: float
    d: float


class Grasp(BaseModel):
    """The grasp frame in the cloud frame: x = approach, y = closing, z = x × y, origin between the fingertips."""

    position: Vec3
    orientation: Quaternion
    rotation: list[float] = Field(description="row-major 3x3; columns = approach, closing, z")
    approach: Vec3
    closing: Vec3
    width: float
    depth: float
    score: float = Field(description="in [0, 1]")
    quality_class: int = Field(description="1 (worst) .. 5 (best); 0 = not force closure")
    mu_min: float
    metrics: dict[str, float]
    object_id: int
    contacts: list[Vec3]
    pick: int = Field(description="its object's pick_order (0 = the first pick); -1 = not ordered")
    learned_class: int = Field(description="the learned network's class 1 (worst) .. 5 (best); 0 = not scored by it")
    class_probabilities: list[float] = Field(description="P(class 1) .. P(class 5); empty when not scored")


class PlanResponse(BaseModel):
    frame: str
    objects: list[SceneObject]
    support_plane: Plane
    grasps: list[Grasp] = Field(description="ranked, best first")
    timings_ms: dict[str, float]
    counts: dict[str, int]
    versions: dict[str, str]
    pick_order: list[int] = Field(description="SceneObject ids, the first pick first")


class ErrorBody(BaseModel):
    code: str = Field(description="gRPC-style status name, e.g. INVALID_ARGUMENT")
    field: str = Field(description="the request field at fault, dotted; empty when none")
    message: str
    detail: str = Field(description='"<field>: <message>"')


# Conversion ------------------------------------------------------------------------
def _field_from_loc(loc: tuple[Any, ...]) -> str:
    # Drop union branch tags pydantic adds ("str", "list[list[float]]").
    parts = [str(p) for p in loc if not (isinstance(p, str) and ("[" in p or p in ("str", "int", "float", "bool")))]
    return ".".join(parts)


def validation_error(exc: ValidationError, prefix: str = "") -> InvalidArgument:
    first = exc.errors(include_url=False)[0]
    field = _field_from_loc(tuple(first.get("loc", ())))
    field = ".".join(p for p in (prefix, field) if p) or "body"
    message = first.get("msg", "invalid")
    if field.startswith("cloud.points"):
        field, message = (
            "cloud.points",
            "must be a base64 string (3*N little-endian float32) or a list of [x, y, z] number triples",
        )
    return InvalidArgument(field, message)


def parse_request_json(body: bytes) -> PlanRequest:
    try:
        return PlanRequest.model_validate_json(body)
    except ValidationError as exc:
        raise validation_error(exc) from None


def parse_options_json(text: str | None, field: str = "options") -> PlanOptions | None:
    if not text:
        return None
    try:
        return PlanOptions.model_validate_json(text)
    except ValidationError as exc:
        raise validation_error(exc, field) from None


def parse_pose_json(text: str | None, field: str = "camera_pose") -> Pose | None:
    if not text:
        return None
    try:
        return Pose.model_validate_json(text)
    except ValidationError as exc:
        raise validation_error(exc, field) from None


def _b64(text: str, field: str) -> bytes:
    try:
        return base64.b64decode(text, validate=True)
    except (binascii.Error, ValueError):
        raise InvalidArgument(field, "is not valid base64") from None


def pose_to_domain(pose: Pose | None, field: str = "cloud.camera_pose"):
    if pose is None:
        return None
    position = pose.position.model_dump() if pose.position is not None else None
    orientation = pose.orientation.model_dump() if pose.orientation is not None else None
    return camera_pose_from_wire(position, orientation, field)


def options_to_domain(options: PlanOptions | None, *, frame: str | None = None, camera_pose=None) -> params.PlanOptions:
    mapping = options.model_dump(exclude_none=True) if options is not None else {}
    return plan_options_from_wire(mapping, frame=frame, camera_pose=camera_pose)


def request_to_domain(
    request: PlanRequest, *, max_list_points: int
) -> tuple[np.ndarray, np.ndarray | None, params.PlanOptions]:
    cloud = request.cloud
    if isinstance(cloud.points, str):
        points = points_from_bytes(_b64(cloud.points, "cloud.points"), "cloud.points")
    else:
        points = points_from_list(cloud.points, max_list_points, "cloud.points")
    rgb = rgb_from_bytes(_b64(cloud.rgb, "cloud.rgb"), len(points), "cloud.rgb") if cloud.rgb else None
    options = options_to_domain(request.options, frame=cloud.frame, camera_pose=pose_to_domain(cloud.camera_pose))
    return points, rgb, options


def _v(values) -> dict[str, float]:
    x, y, z = (float(v) for v in values)
    return {"x": x, "y": y, "z": z}


def _q(values) -> dict[str, float]:
    x, y, z, w = (float(v) for v in values)
    return {"x": x, "y": y, "z": z, "w": w}


def plan_to_rest(result: Plan) -> dict[str, Any]:
    """``Plan`` -> the ``PlanResponse`` JSON (a plain dict; same fields as graspd.v1.PlanResponse)."""

    objects = [
        {
            "id": int(obj.id),
            "point_count": int(obj.point_count),
            "centroid": _v(obj.centroid),
            "box": {
                "center": _v(obj.box.center),
                "orientation": _q(Rotation.from_matrix(obj.box.rotation).as_quat()),
                "rotation": [float(v) for v in np.asarray(obj.box.rotation).reshape(9)],
                "extent": _v(obj.box.extent),
            },
            "support_height": float(obj.support_height),
            "top_height": float(obj.top_height),
            "shape_class": obj.shape_class,
            "shape_confidence": float(obj.shape_confidence),
            "shape_probabilities": {k: float(v) for k, v in obj.shape_probabilities.items()},
            "size_class": obj.size_class,
            "relations": [
                {"other_id": int(r.other_id), "kind": r.kind, "probability": float(r.probability)}
                for r in obj.relations
            ],
            "order_set": obj.order_set,
            "pick_order": int(obj.pick_order),
            # absent until the order stage ran, as in the proto (an unset message)
            **(
                {}
                if obj.security is None
                else {
                    "security": {
                        "relation": float(obj.security.relation),
                        "shape": float(obj.security.shape),
                        "size": float(obj.security.size),
                        "total": float(obj.security.total),
                    }
                }
            ),  # fmt: skip
        }
        for obj in result.objects
    ]
    pick_of = {int(obj.id): int(obj.pick_order) for obj in result.objects}
    grasps = result.grasps
    quats = grasps.quats_xyzw
    grasp_list = []
    for i in range(len(grasps)):
        rotation = grasps.rotation_matrices[i]
        grasp_list.append(
            {
                "position": _v(grasps.positions[i]),
                "orientation": _q(quats[i]),
                "rotation": [float(v) for v in rotation.reshape(9)],
                "approach": _v(rotation[:, 0]),
                "closing": _v(rotation[:, 1]),
                "width": float(grasps.widths[i]),
                "depth": float(grasps.depths[i]),
                "score": float(grasps.scores[i]),
                "quality_class": int(grasps.quality_classes[i]),
                "mu_min": float(grasps.mu_min[i]),
                "metrics": {name: float(v) for name, v in zip(METRIC_NAMES, grasps.metrics[i])},
                "object_id": int(grasps.object_ids[i]),
                "contacts": [_v(p) for p in grasps.contacts[i]],
                "pick": pick_of.get(int(grasps.object_ids[i]), -1),
                "learned_class": int(grasps.learned_classes[i]),
                "class_probabilities": grasps.class_probabilities[i].tolist() if grasps.learned_classes[i] > 0 else [],
            }
        )
    a, b, c, d = (float(v) for v in result.support_plane)
    return {
        "frame": result.frame,
        "objects": objects,
        "support_plane": {"a": a, "b": b, "c": c, "d": d},
        "grasps": grasp_list,
        "timings_ms": {k: float(v) for k, v in result.timings_ms.items()},
        "counts": {k: int(v) for k, v in result.counts.items()},
        "versions": {k: str(v) for k, v in result.versions.items()},
        "pick_order": [int(i) for i in result.pick_order],
    }
