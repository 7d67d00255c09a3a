"""pydantic <-> domain for the REST API. The models mirror ``graspd.v1`` field for field.

Request JSON (``POST /v1/plan``, ``Content-Type: application/json``)::

    {"cloud": {"points": "<base64 of 3*N little-endian float32>" | [[x, y, z], ...],
               "rgb": "<base64 of 3*N uint8>", "frame": "base",
               "camera_pose": {"position": {"x": 0, "y": 0, "z": 1},
                               "orientation": {"x": 0, "y": 0, "z": 0, "w": 1}}},
     "options": {"voxel_size": 0.005, "gripper": {"preset": "baxter_electric"}, ...}}

Every option is optional; unset means the default in ``service/core/params.py``, and
the "default X" each option's description states is read off those params, not typed
here. Units are metres, quaternions (x, y, z, w); see ``proto/graspd/v1/graspd.proto``.

The request models parse the body. The response is the ProtoJSON of the gRPC
``PlanResponse`` message (``plan_to_rest``), so the two transports cannot drift; the
response models (``PlanResponse`` and the ``...Json`` models it holds) only describe
that JSON in OpenAPI, and ``tests/test_contract.py`` checks them against the proto
field for field.
"""

from __future__ import annotations

import base64
import binascii
from typing import Any, Literal

import numpy as np
from google.protobuf import json_format
from google.protobuf.message import Message
from pydantic import BaseModel, ConfigDict, Field, ValidationError, field_validator
from pydantic_core import PydanticCustomError

from service.core import depth_io, params
from service.core.cloud_io import points_from_bytes, points_from_list, rgb_from_bytes
from service.core.errors import InvalidArgument
from service.core.params import METRIC_NAMES
from service.core.results import DeclineCode, Plan, WarningCode
from service.core.transform import Transform
from service.serving.settings import Settings
from service.serving.wire import (
    CloudInput,
    camera_pose_from_wire,
    cloud_from_depth,
    depth_image_from_wire,
    option_default,
    plan_options_from_wire,
    plan_to_response,
    target_from_wire,
)


def _number(value: float) -> str:
    text = repr(float(value)) if isinstance(value, float) else str(value)
    return text[:-2] if text.endswith(".0") else text


def _default_text(value: Any) -> str:
    """A default as the descriptions state it: ``0.005``, ``"convexity"``, ``true``,
    ``0.7, 0.05, 0.1``, ``cube 0.1, cylinder 0.2``."""
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        return f'"{value}"'
    if isinstance(value, dict):
        return ", ".join(f"{key} {_number(v)}" for key, v in value.items())
    if isinstance(value, tuple | list):
        return ", ".join(_number(v) for v in value)
    return _number(value)


def _option(wire: str, text: str = "") -> Any:
    """An optional request field whose description ends with the server's default for ``wire``."""
    default = f"default {_default_text(option_default(wire))}"
    return Field(None, description=f"{text}; {default}" if text else default)


class _Request(BaseModel):
    model_config = ConfigDict(extra="forbid")


# Request value types (the response has its own, all fields always present) ---------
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
class Intrinsics(_Request):
    """Pinhole intrinsics in pixels (ROS CameraInfo's K)."""

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int


class DepthImage(_Request):
    data: str = Field(description="base64 of height*width little-endian values, row-major; 0 / NaN = no depth")
    encoding: Literal["UINT16", "FLOAT32"] = Field(description="UINT16: units of depth_scale m; FLOAT32: m")
    depth_scale: float | None = Field(
        None, description=f"UINT16 only: m per unit, in (0, 1]; default {_number(depth_io.DEFAULT_DEPTH_SCALE)}"
    )
    intrinsics: Intrinsics
    rgb: str | None = Field(None, description="base64 of height*width*3 uint8 (r, g, b), registered to the depth")


class PointCloud(_Request):
    points: str | list[list[float]] | None = Field(
        None,
        description="base64 of 3*N little-endian float32 (x, y, z) in metres, or (small clouds only) "
        "a nested list [[x, y, z], ...] of at most the server's max_list_points "
        f"(default {Settings.model_fields['max_list_points'].default}) points; or give depth instead",
    )
    rgb: str | None = Field(
        None, description="base64 of 3*N uint8 (r, g, b); segmentation uses it (options.segmentation.color_distance)"
    )
    frame: str | None = _option("cloud.frame", 'the cloud frame, e.g. "base" or "camera"')
    camera_pose: Pose | None = Field(None, description="T_frame_camera: the camera in the cloud frame")
    depth: DepthImage | None = Field(
        None,
        description="instead of points: a depth image the server deprojects (pinhole, OpenCV optical frame) and "
        'maps into frame by camera_pose; without a pose the points stay in the camera frame (frame "camera")',
    )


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
    preset: str | None = _option("options.gripper.preset", "named preset")
    geometry: GripperGeometry | None = None


def _filter(name: str, text: str = "") -> Any:
    return _option(f"options.filter.{name}", text)


class FilterOptions(_Request):
    outlier_radius: float | None = _filter("outlier_radius", "epsilon, m")
    outlier_mean_distance: float | None = _filter("outlier_mean_distance", "d_thre, m")
    outlier_min_neighbors: int | None = _filter("outlier_min_neighbors")


def _segmentation(name: str, text: str = "") -> Any:
    return _option(f"options.segmentation.{name}", text)


class SegmentationOptions(_Request):
    method: str | None = _segmentation("method", '"convexity" (LCCP-style) or "dbscan"')
    plane_distance: float | None = _segmentation("plane_distance")
    plane_iterations: int | None = _segmentation("plane_iterations")
    min_height: float | None = _segmentation("min_height")
    patch_size: float | None = _segmentation("patch_size")
    normal_radius: float | None = _segmentation("normal_radius")
    concavity_tolerance_deg: float | None = _segmentation("concavity_tolerance_deg")
    adjacency_distance: float | None = _segmentation("adjacency_distance")
    dbscan_eps: float | None = _segmentation("dbscan_eps")
    dbscan_min_points: int | None = _segmentation("dbscan_min_points")
    min_points: int | None = _segmentation("min_points")
    max_mean_height: float | None = _segmentation("max_mean_height")
    step_tolerance: float | None = _segmentation(
        "step_tolerance", "LCCP smoothness: plane offset between adjacent patches, m"
    )
    color_distance: float | None = _segmentation(
        "color_distance",
        "the colour cue for clouds with rgb: adjacent patches whose mean colours (RGB in [0, 1]) are further "
        "apart are not joined; 0 = geometry only",
    )
    merge_concave_depth: float | None = _segmentation(
        "merge_concave_depth",
        "adjacent segments whose meeting points lie within this of their union's convex hull are one concave "
        "object's pieces and are merged, m; 0 = off",
    )
    body_depth: float | None = _segmentation(
        "body_depth",
        "segments joined at this depth (as merge_concave_depth joins them) are one rigid body for the success "
        "scorer's weight features; they stay separate objects with their own grasps, m; 0 = each its own body",
    )


def _sampling(name: str, text: str = "") -> Any:
    return _option(f"options.sampling.{name}", text)


class SamplingOptions(_Request):
    seeds_per_object: int | None = _sampling("seeds_per_object")
    orientations: int | None = _sampling("orientations")
    level_orientations: int | None = _sampling(
        "level_orientations", "per seed, also its most level partner with this many near-downward approaches"
    )
    max_approach_angle_deg: float | None = _sampling(
        "max_approach_angle_deg", "the approach at most this far from approach_axis, never from under the table"
    )
    approach_axis: Vec3 | None = Field(
        None,
        description="the approach cone's axis, a direction in the cloud frame (any length > 0); "
        "unset = straight down into the support plane",
    )
    reachable_box: Workspace | None = Field(
        None,
        description="grasp positions outside this box (cloud frame) are dropped; unset = anywhere; an object "
        'with every grasp outside the cone or the box gets decline_code "OUT_OF_REACH"',
    )
    contact_depth: float | None = _sampling("contact_depth")
    shallow_contact_depth: float | None = _sampling(
        "shallow_contact_depth",
        "an object with no collision-free grasp at contact_depth is sampled again this shallow (0 = off)",
    )
    width_margin: float | None = _sampling("width_margin")
    complete_hidden_sides: bool | None = _sampling("complete_hidden_sides", "infer unseen side walls before sampling")
    proposal_weight: float | None = _sampling(
        "proposal_weight",
        "share of each object's seeds placed where the grasp-proposal network scores it graspable "
        "(0 = off; above 0 needs the server's proposal model)",
    )
    candidates: str | None = _sampling(
        "candidates",
        '"antipodal" (the seeded antipodal sampler) or "graph" (the grasp-proposal network\'s poses, '
        "through the same checks and scorer; needs the server's proposal model)",
    )


def _scoring(name: str, text: str = "") -> Any:
    return _option(f"options.scoring.{name}", text)


class ScoringOptions(_Request):
    flatness_neighbors: int | None = _scoring("flatness_neighbors")
    nms_distance: float | None = _scoring("nms_distance")
    nms_angle_deg: float | None = _scoring("nms_angle_deg")


def _ordering(name: str, text: str = "") -> Any:
    return _option(f"options.ordering.{name}", text)


class OrderingOptions(_Request):
    """The security score delta = psi + phi + omega (stacked-objects paper, Sec. 4.3)."""

    relation_discrete: float | None = _ordering("relation_discrete", "psi of an object in no relation (Q_C)")
    relation_top: float | None = _ordering("relation_top", "psi of an object on / leaning on another (Q_D)")
    relation_bottom: float | None = _ordering("relation_bottom", "psi of the others in a relation (Q_E)")
    class_scores: dict[str, float] | None = _ordering(
        "class_scores", "phi by shape class; set keys override those classes only"
    )
    size_small: float | None = _ordering("size_small", "omega of a small object")
    size_medium: float | None = _ordering("size_medium", "omega of a medium object")
    size_large: float | None = _ordering("size_large", "omega of a large object")
    small_max_extent: float | None = _ordering("small_max_extent", "largest box side of a small object, m")
    medium_max_extent: float | None = _ordering("medium_max_extent", "largest box side of a medium object, m")
    relation_min_probability: float | None = _ordering(
        "relation_min_probability", "a relation counts from this probability"
    )


class DeclineOptions(_Request):
    """Objects the plan gives no grasps on purpose; the reason is in SceneObject.declined / decline_code."""

    min_p_success: float | None = Field(
        None,
        description="decline an object whose best grasp has a p_success below this, in [0, 1] (0 = off); above 0 "
        "it needs the server's success calibration for the scorer; unset: the calibration's default_min_p_success "
        "(0 = off when it has none, or when the server has no calibration), under the success scorer the "
        "executed-success model's",
    )
    check_width: bool | None = _option(
        "options.decline.check_width",
        "decline an object wider than the gripper's max_width in every direction (its box's narrowest side, "
        "hidden sides completed)",
    )

    @field_validator("min_p_success", mode="before")
    @classmethod
    def _a_number(cls, value: Any) -> Any:
        """A probability comes as a JSON number: say the range for anything else, as for one out of it."""
        if value is None or (isinstance(value, int | float) and not isinstance(value, bool)):
            return value
        low, high = params.P_SUCCESS_RANGE
        context = {"low": low, "high": high, "value": repr(value)}
        raise PydanticCustomError("p_success", "must be a number in [{low}, {high}], got {value}", context)


class PlanOptions(_Request):
    """All optional; unset = the defaults in service/core/params.py."""

    workspace: Workspace | None = Field(None, description="passthrough box in the cloud frame; unset = no crop")
    voxel_size: float | None = _option("options.voxel_size", "voxel-grid edge, m (0 = no downsampling)")
    gripper: Gripper | None = None
    grasps_per_object: int | None = _option("options.grasps_per_object")
    max_grasps: int | None = _option("options.max_grasps", "in total")
    friction_grid: list[float] | None = _option("options.friction_grid", "strictly increasing mu values")
    metric_weights: list[float] | None = _option(
        "options.metric_weights", f"5 weights in the order {', '.join(METRIC_NAMES)}"
    )
    seed: int | None = _option("options.seed", "seeds every random choice")
    filter: FilterOptions | None = None
    segmentation: SegmentationOptions | None = None
    sampling: SamplingOptions | None = None
    scoring: ScoringOptions | None = None
    scorer: str | None = Field(
        None,
        description='"analytic", "learned", "combined" or "success"; "learned" and "combined" need the server\'s '
        'grasp-quality model, "success" its executed-success model; unset: "success" where that model is '
        'loaded, else "analytic"',
    )
    ordering: OrderingOptions | None = None
    decline: DeclineOptions | None = None


class Pixel(_Request):
    u: int = Field(description="column, from the left")
    v: int = Field(description="row, from the top")


class Target(_Request):
    """What to grasp: one of point, object_id, pixel and mask (graspd.v1 Target)."""

    point: Vec3 | None = Field(
        None, description="the object with an observed point nearest this one (cloud frame), within max_distance"
    )
    object_id: int | None = Field(
        None, description="SceneObject.id from an earlier plan of the same cloud with the same options and seed"
    )
    pixel: Pixel | None = Field(None, description="with cloud.depth: the point at this pixel, then as point")
    mask: str | None = Field(
        None,
        description="with cloud.depth: base64 of height*width uint8, non-zero = in the mask; the object holding "
        "the most of its points within max_distance",
    )
    max_distance: float | None = Field(
        None,
        description=f"for point, pixel and mask, m, in (0, 1]; default {_default_text(params.Target().max_distance)}",
    )


class PlanRequest(_Request):
    cloud: PointCloud
    options: PlanOptions | None = None
    target: Target | None = Field(None, description="unset = grasps on every object")


# Response (documentation of plan_to_rest's JSON) ------------------------------------
class Vec3Json(BaseModel):
    x: float
    y: float
    z: float


class QuaternionJson(BaseModel):
    """Unit quaternion, (x, y, z, w) order."""

    x: float
    y: float
    z: float
    w: float


class OrientedBoxJson(BaseModel):
    center: Vec3Json
    orientation: QuaternionJson
    rotation: list[float] = Field(description="row-major 3x3; columns = box axes")
    extent: Vec3Json


class RelationJson(BaseModel):
    other_id: int
    kind: str = Field(
        description='"supports", "supported_by", "leans_on" or "leaned_on_by", from the owning object\'s view'
    )
    probability: float


class SecurityScoreJson(BaseModel):
    relation: float = Field(description="psi")
    shape: float = Field(description="phi")
    size: float = Field(description="omega")
    total: float = Field(description="delta = psi + phi + omega")


class SceneObjectJson(BaseModel):
    id: int
    point_count: int
    centroid: Vec3Json
    box: OrientedBoxJson
    support_height: float
    top_height: float
    shape_class: str = Field(description='"cube", "cylinder", "pyramid", "other"; "unknown" without a shape classifier')
    shape_confidence: float
    shape_probabilities: dict[str, float]
    size_class: str = Field(description='"small", "medium", "large"')
    relations: list[RelationJson]
    order_set: str = Field(description='"discrete" (Q_C), "top" (Q_D) or "bottom" (Q_E)')
    security: SecurityScoreJson | None = Field(None, description="absent until the order stage ran")
    pick_order: int = Field(
        description="0 = pick first; -1 = not ordered (no relation model; declined; or it waits for a declined object)"
    )
    declined: str = Field(
        description='why it got no grasps, in words; "" when it was not declined and grasps were found'
    )
    decline_code: DeclineCode = Field(
        description='"WIDER_THAN_OPENING" and "BELOW_MIN_P_SUCCESS" (declines), "NO_CANDIDATE" (no grasp found), '
        '"OUT_OF_REACH" (grasps only outside the sampling reach limit), "NOT_DECLINED"'
    )


class PlaneJson(BaseModel):
    """a x + b y + c z + d = 0 in the cloud frame, (a, b, c) unit normal pointing up."""

    a: float
    b: float
    c: float
    d: float


class GraspJson(BaseModel):
    """The grasp frame in the cloud frame: x = approach, y = closing, z = x × y, origin between the fingertips."""

    position: Vec3Json
    orientation: QuaternionJson
    rotation: list[float] = Field(description="row-major 3x3; columns = approach, closing, z")
    approach: Vec3Json
    closing: Vec3Json
    width: float
    depth: float
    score: float = Field(description="in [0, 1]")
    p_success: float = Field(
        description="calibrated probability that executing it succeeds, in [0, 1]; grasps are ranked by it; "
        '0 when no success calibration applied (versions has no "grasp_success")'
    )
    quality_class: int = Field(description="1 (worst) .. 5 (best); 0 = not force closure")
    mu_min: float
    metrics: dict[str, float]
    object_id: int
    contacts: list[Vec3Json]
    pick: int = Field(description="its object's pick_order (0 = the first pick); -1 = not ordered")
    learned_class: int = Field(description="the learned network's class 1 (worst) .. 5 (best); 0 = not scored by it")
    class_probabilities: list[float] = Field(description="P(class 1) .. P(class 5); empty when not scored")


class PlanWarningJson(BaseModel):
    code: WarningCode = Field(description="what looks wrong (graspd.v1 PlanWarning.Code)")
    message: str = Field(description="one sentence, with the numbers")


class PlanResponse(BaseModel):
    frame: str
    objects: list[SceneObjectJson]
    support_plane: PlaneJson
    grasps: list[GraspJson] = Field(description="ranked, best first")
    timings_ms: dict[str, float]
    counts: dict[str, int]
    versions: dict[str, str]
    pick_order: list[int] = Field(description="SceneObject ids, the first pick first")
    warnings: list[PlanWarningJson] = Field(description="suspicious input, in the order found")
    target_object_id: int | None = Field(
        None, description="the object the request's target selected; absent without a target"
    )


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


class UploadIntrinsics(_Request):
    """The ``intrinsics`` query parameter of a depth-image upload: the image gives its size."""

    fx: float
    fy: float
    cx: float
    cy: float


def parse_intrinsics_json(text: str, field: str = "intrinsics") -> UploadIntrinsics:
    try:
        return UploadIntrinsics.model_validate_json(text)
    except ValidationError as exc:
        raise validation_error(exc, field) from None


def parse_target_json(text: str | None, field: str = "target") -> Target | None:
    if not text:
        return None
    try:
        return Target.model_validate_json(text)
    except ValidationError as exc:
        raise validation_error(exc, field) from None


def depth_upload_to_domain(
    data: bytes,
    intrinsics: UploadIntrinsics,
    depth_scale: float | None,
    frame: str | None,
    camera_pose: Transform | None,
    field: str = "body",
) -> CloudInput:
    """A depth-image file (16-bit PNG or (H, W) .npy) and the query's intrinsics -> the cloud."""
    values, encoding = depth_io.depth_from_file(data, field)
    height, width = values.shape
    k = depth_io.Intrinsics(
        fx=intrinsics.fx, fy=intrinsics.fy, cx=intrinsics.cx, cy=intrinsics.cy, width=width, height=height
    )
    depth = depth_io.depth_from_bytes(values.tobytes(), encoding, depth_scale, k, field)
    return cloud_from_depth(depth_io.DepthImage(depth, k), frame, camera_pose)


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


def pose_to_domain(pose: Pose | None, field: str = "cloud.camera_pose") -> Transform | None:
    if pose is None:
        return None
    position = pose.position.model_dump() if pose.position is not None else None
    orientation = pose.orientation.model_dump() if pose.orientation is not None else None
    return camera_pose_from_wire(position, orientation, field)


def options_to_domain(
    options: PlanOptions | None,
    *,
    frame: str | None = None,
    camera_pose: Transform | None = None,
    target: params.Target | None = None,
) -> params.PlanOptions:
    mapping = options.model_dump(exclude_none=True) if options is not None else {}
    return plan_options_from_wire(mapping, frame=frame, camera_pose=camera_pose, target=target)


def target_to_domain(target: Target | None, cloud: CloudInput | None = None) -> params.Target | None:
    if target is None:
        return None
    mapping = target.model_dump(exclude_none=True)
    if target.mask is not None:
        mapping["mask"] = _b64(target.mask, "target.mask")
    return target_from_wire(mapping, cloud)


def _cloud_input(cloud: PointCloud, max_list_points: int) -> CloudInput:
    camera_pose = pose_to_domain(cloud.camera_pose)
    if cloud.depth is not None:
        if cloud.points is not None or cloud.rgb:
            raise InvalidArgument("cloud", "give points or depth, not both (colour for depth goes in cloud.depth.rgb)")
        depth = cloud.depth.model_dump(exclude_none=True)
        depth["data"] = _b64(cloud.depth.data, "cloud.depth.data")
        if cloud.depth.rgb:
            depth["rgb"] = _b64(cloud.depth.rgb, "cloud.depth.rgb")
        return cloud_from_depth(depth_image_from_wire(depth), cloud.frame, camera_pose)
    if cloud.points is None:
        raise InvalidArgument("cloud", "required: points or depth")
    if isinstance(cloud.points, str):
        points = points_from_bytes(_b64(cloud.points, "cloud.points"), "cloud.points")
    else:
        points = points_from_list(cloud.points, max_list_points, "cloud.points")
    rgb = rgb_from_bytes(_b64(cloud.rgb, "cloud.rgb"), len(points), "cloud.rgb") if cloud.rgb else None
    return CloudInput(points, rgb, cloud.frame, camera_pose)


def request_to_domain(
    request: PlanRequest, *, max_list_points: int
) -> tuple[np.ndarray, np.ndarray | None, params.PlanOptions]:
    decoded = _cloud_input(request.cloud, max_list_points)
    target = target_to_domain(request.target, decoded)
    options = options_to_domain(request.options, frame=decoded.frame, camera_pose=decoded.camera_pose, target=target)
    return decoded.points, decoded.rgb, options


def plan_to_rest(result: Plan) -> dict[str, Any]:
    """``Plan`` -> the ``PlanResponse`` JSON: the ProtoJSON of the gRPC response, proto field names.

    Fields without presence (numbers, strings, lists, maps) always appear, zeros and
    empties too; an unset message field (``security`` before ordering) stays absent.
    """
    response = plan_to_response(result)
    data = json_format.MessageToDict(
        response, preserving_proto_field_name=True, always_print_fields_with_no_presence=True
    )
    return _in_field_order(data, response)


def _in_field_order(data: dict[str, Any], message: Message) -> dict[str, Any]:
    """``data`` (``message``'s ProtoJSON) with its keys in the proto's field order, nested
    messages too. MessageToDict appends the zero-valued fields after the set ones, so a
    reader of the JSON would find ``id`` last whenever it is 0; the content is the same."""
    out: dict[str, Any] = {}
    for field in message.DESCRIPTOR.fields:
        if field.name not in data:
            continue
        value = data[field.name]
        nested = field.message_type
        if nested is not None and not nested.GetOptions().map_entry:
            sub = getattr(message, field.name)
            if isinstance(value, list):
                value = [_in_field_order(item, item_message) for item, item_message in zip(value, sub, strict=True)]
            else:
                value = _in_field_order(value, sub)
        out[field.name] = value
    return out
