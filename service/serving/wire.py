"""The wire contract, ``graspd.v1``, in one module: request -> domain and ``Plan`` -> response.

Both transports go through here. gRPC hands over its ``PlanRequest`` message; REST
(``service.serving.rest.schema``) turns its JSON body into the same nested
mapping of options and encodes its response from ``plan_to_response``'s message,
so the two answer field for field alike.

``OPTION_PATHS`` is the one table between the request's option paths
(``options.metric_weights``) and the ``PlanOptions`` attributes they set
(``score.weights``). It builds ``PlanOptions`` from the wire, and it turns the
attribute path a ``service.core.params`` validator names back into the request
path (``wire_error``), so clients read the field they sent. Besides the generated
code, this is the only module that builds or reads protobuf messages.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterator, Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from google.protobuf.message import Message
from scipy.spatial.transform import Rotation

from service.core.cloud_io import points_from_bytes, rgb_from_bytes
from service.core.depth_io import (
    Deprojected,
    DepthImage,
    Intrinsics,
    deproject,
    depth_from_bytes,
    mask_from_bytes,
    pixel_point,
    rgb_image_from_bytes,
)
from service.core.errors import GraspdError, InvalidArgument
from service.core.gripper import DEFAULT_GRIPPER, GripperGeometry, gripper_preset
from service.core.params import (
    METRIC_NAMES,
    DeclineParams,
    FilterParams,
    OrderParams,
    PlanOptions,
    SampleParams,
    ScoreParams,
    SegmentParams,
    Target,
    Workspace,
)
from service.core.results import Plan, SceneObject
from service.core.transform import Transform
from service.proto import graspd_pb2 as pb

# Request path -> ``PlanOptions`` attribute path. A row ending in ``.*`` maps every field
# of that graspd.v1 sub-message onto the params field of the same name; ``None`` marks
# an option that sets no attribute of its own (the preset picks the base geometry
# that ``gripper.geometry`` overrides).
OPTION_PATHS: dict[str, str | None] = {
    "cloud.frame": "frame",
    "cloud.camera_pose": "camera_pose",
    "options.workspace": "filter.workspace",
    "options.voxel_size": "filter.voxel_size",
    "options.filter.*": "filter.*",
    "options.segmentation.*": "segment.*",
    "options.sampling.*": "sample.*",
    "options.grasps_per_object": "score.grasps_per_object",
    "options.max_grasps": "score.max_grasps",
    "options.friction_grid": "score.friction_grid",
    "options.metric_weights": "score.weights",
    "options.scorer": "score.scorer",
    "options.scoring.*": "score.*",
    "options.ordering.*": "order.*",
    "options.decline.*": "decline.*",
    "options.gripper.preset": None,
    "options.gripper.geometry.*": "gripper.*",
    "options.seed": "seed",
    "target": "target",
}
# ``PlanOptions`` attributes no request can set; each one is a deliberate choice.
SERVER_ONLY: frozenset[str] = frozenset()

# PlanOptions attribute -> the params section it holds (``gripper`` is built from its preset).
_SECTION_TYPES: dict[str, type] = {
    "filter": FilterParams,
    "segment": SegmentParams,
    "sample": SampleParams,
    "score": ScoreParams,
    "order": OrderParams,
    "decline": DeclineParams,
}
_VEC3 = "graspd.v1.Vec3"
_QUAT = "graspd.v1.Quaternion"


def _is_map(field: FieldDescriptor) -> bool:
    return field.message_type is not None and field.message_type.GetOptions().map_entry


def field_at(path: str) -> FieldDescriptor:
    """The ``graspd.v1`` field at a request path (``options.segmentation.method``)."""
    head, *rest = path.split(".")
    field = pb.DESCRIPTOR.message_types_by_name["PlanRequest"].fields_by_name[head]
    for name in rest:
        field = sub_message(field).fields_by_name[name]
    return field


def sub_message(field: FieldDescriptor) -> Descriptor:
    """The message type of a message field; KeyError for a scalar one, as for an unknown name."""
    if field.message_type is None:
        raise KeyError(f"{field.full_name} is not a message")
    return field.message_type


def _expand(table: Mapping[str, str | None]) -> dict[str, str | None]:
    """``.*`` rows -> one row per field of the sub-message, in the proto's field order."""
    rows: dict[str, str | None] = {}
    for wire, attribute in table.items():
        if not wire.endswith(".*"):
            rows[wire] = attribute
            continue
        assert attribute is not None and attribute.endswith(".*"), wire
        for field in sub_message(field_at(wire[:-2])).fields:
            rows[f"{wire[:-2]}.{field.name}"] = f"{attribute[:-2]}.{field.name}"
    return rows


# Every option leaf: request path -> attribute path, and back.
WIRE_TO_PARAMS: dict[str, str | None] = _expand(OPTION_PATHS)
PARAMS_TO_WIRE: dict[str, str] = {attr: wire for wire, attr in WIRE_TO_PARAMS.items() if attr is not None}


def wire_path(field: str) -> str:
    """An attribute path (``order.class_scores.sphere``) -> its request path
    (``options.ordering.class_scores.sphere``). A path the table does not know stays
    as it is: ``cloud.points`` and the other request-level fields."""
    parts = field.split(".")
    for end in range(len(parts), 0, -1):
        wire = PARAMS_TO_WIRE.get(".".join(parts[:end]))
        if wire is not None:
            return ".".join([wire, *parts[end:]])
    return field


def wire_error(error: GraspdError) -> GraspdError:
    """The same error, naming the field by its request path."""
    field = wire_path(error.field)
    return error if field == error.field else type(error)(field, error.message)


def option_default(wire: str) -> Any:
    """The value the server uses when a request leaves the option at ``wire`` unset."""
    if wire == "options.gripper.preset":
        return DEFAULT_GRIPPER
    attribute = WIRE_TO_PARAMS[wire]
    assert attribute is not None, wire
    value: Any = PlanOptions()
    for name in attribute.split("."):
        value = getattr(value, name)
    return value


# Wire mapping -> PlanOptions ------------------------------------------------------
def _vec3(value: Any, field: str) -> tuple[float, float, float]:
    if value is None:
        raise InvalidArgument(field, "required (x, y, z in m)")
    if isinstance(value, Mapping):
        value = (value.get("x", 0.0), value.get("y", 0.0), value.get("z", 0.0))
    values = tuple(float(v) for v in value)
    if len(values) != 3 or not np.isfinite(values).all():
        raise InvalidArgument(field, f"must be 3 finite numbers, got {list(values)}")
    return values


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


def _workspace(value: Mapping[str, Any], field: str) -> Workspace:
    return Workspace(
        lower=_vec3(value.get("lower"), f"{field}.lower"), upper=_vec3(value.get("upper"), f"{field}.upper")
    )


def depth_image_from_wire(value: Mapping[str, Any], field: str = "cloud.depth") -> DepthImage:
    """The request's ``cloud.depth`` mapping (``data`` and ``rgb`` as bytes, ``encoding`` by
    name or number) -> a validated ``DepthImage``."""
    given = value.get("intrinsics")
    if not given:
        raise InvalidArgument(f"{field}.intrinsics", "required (fx, fy, cx, cy, width, height in pixels)")
    intrinsics = Intrinsics(
        fx=float(given.get("fx", 0.0)),
        fy=float(given.get("fy", 0.0)),
        cx=float(given.get("cx", 0.0)),
        cy=float(given.get("cy", 0.0)),
        width=int(given.get("width", 0)),
        height=int(given.get("height", 0)),
    )
    encoding = value.get("encoding", "ENCODING_UNSPECIFIED")
    if isinstance(encoding, int):
        encoding = pb.DepthImage.Encoding.Name(encoding)
    if encoding == "ENCODING_UNSPECIFIED":
        raise InvalidArgument(f"{field}.encoding", "required: UINT16 (units of depth_scale m) or FLOAT32 (m)")
    depth = depth_from_bytes(bytes(value.get("data", b"")), str(encoding), value.get("depth_scale"), intrinsics, field)
    rgb = rgb_image_from_bytes(bytes(value.get("rgb", b"")), intrinsics, f"{field}.rgb")
    return DepthImage(depth, intrinsics, rgb)


@dataclass(frozen=True)
class CloudInput:
    """The request's cloud as the pipeline takes it, from points or a depth image."""

    points: np.ndarray  # (N, 3) float32, cloud frame
    rgb: np.ndarray | None  # (N, 3) uint8
    frame: str | None  # the frame the request named (None: the default)
    camera_pose: Transform | None  # T_frame_camera; identity for a depth image given without one
    image: DepthImage | None = None
    deprojected: Deprojected | None = None


def cloud_from_depth(image: DepthImage, frame: str | None, camera_pose: Transform | None) -> CloudInput:
    """Deproject and map into ``frame`` by ``camera_pose``; without a pose the cloud is the
    camera's frame ("camera" unless named) and the camera sits at its origin."""
    deprojected = deproject(image)
    if camera_pose is None:
        return CloudInput(
            deprojected.points, deprojected.rgb, frame or "camera", Transform.identity(), image, deprojected
        )
    points = camera_pose.apply(deprojected.points.astype(np.float64)).astype("<f4")
    return CloudInput(points, deprojected.rgb, frame, camera_pose, image, deprojected)


def target_from_wire(
    value: Mapping[str, Any] | None, cloud: CloudInput | None = None, field: str = "target"
) -> Target | None:
    """The request's ``target`` mapping -> ``Target``: ``point`` (x, y, z), ``object_id``, or with
    a depth image ``pixel`` (u, v) or ``mask`` (bytes), and ``max_distance``."""
    if not value:
        return None
    known = ("point", "object_id", "pixel", "mask", "max_distance")
    unknown = set(value) - set(known)
    if unknown:
        raise InvalidArgument(f"{field}.{sorted(unknown)[0]}", f"unknown field; known: {', '.join(known)}")
    max_distance = value.get("max_distance")
    distance = float(max_distance) if max_distance is not None else Target().max_distance
    point, mask_points = value.get("point"), None
    for name in ("pixel", "mask"):
        if value.get(name) is not None and (cloud is None or cloud.image is None):
            raise InvalidArgument(f"{field}.{name}", "needs a depth image (cloud.depth), not points")
    if cloud is not None and cloud.image is not None and cloud.deprojected is not None:
        pose = cloud.camera_pose or Transform.identity()
        if value.get("pixel") is not None:
            pixel = value["pixel"]
            u, v = int(pixel.get("u", 0)), int(pixel.get("v", 0))
            point = tuple(pose.apply(pixel_point(cloud.image, u, v, field=f"{field}.pixel")))
        if value.get("mask") is not None:
            mask = mask_from_bytes(bytes(value["mask"]), cloud.image.intrinsics, f"{field}.mask")
            inside = mask.reshape(-1)[cloud.deprojected.pixels]
            mask_points = cloud.points[inside].astype(np.float64)
    object_id = value.get("object_id")
    return Target(
        point=_vec3(point, f"{field}.point") if point is not None else None,
        object_id=int(object_id) if object_id is not None else None,
        mask_points=mask_points,
        max_distance=distance,
    )


def _floats(value: Any, _field: str) -> tuple[float, ...]:
    return tuple(float(v) for v in value)


def _class_scores(value: Mapping[str, Any], _field: str) -> dict[str, float]:
    # set classes override the defaults, the rest stay
    return {**OrderParams().class_scores, **{str(k): float(v) for k, v in value.items()}}


# Options whose wire value is not already the attribute's value; the rest pass as they are.
_CONVERT: dict[str, Callable[[Any, str], Any]] = {
    "options.workspace": _workspace,
    "options.sampling.reachable_box": _workspace,
    "options.sampling.approach_axis": _vec3,
    "options.voxel_size": lambda value, _field: float(value),
    "options.grasps_per_object": lambda value, _field: int(value),
    "options.max_grasps": lambda value, _field: int(value),
    "options.friction_grid": _floats,
    "options.metric_weights": _floats,
    "options.scorer": lambda value, _field: str(value),
    "options.ordering.class_scores": _class_scores,
    "options.seed": lambda value, _field: int(value),
}


def _known_under(prefix: str) -> list[str]:
    """The option names directly under ``prefix`` (``options``, ``options.segmentation``)."""
    depth = prefix.count(".") + 1
    names = [wire.split(".")[depth] for wire in WIRE_TO_PARAMS if wire.startswith(f"{prefix}.")]
    return list(dict.fromkeys(names))


def _leaves(mapping: Mapping[str, Any], prefix: str = "options") -> Iterator[tuple[str, Any]]:
    """(request path, value) of every option set in ``mapping``; unknown names are the request's error."""
    for name in sorted(mapping):
        value, path = mapping[name], f"{prefix}.{name}"
        if path in WIRE_TO_PARAMS:
            field = field_at(path)
            # proto3 cannot tell an unset repeated (or map) field from an empty one: empty = default
            if value is None or (field.is_repeated and not value):
                continue
            yield path, value
        elif _known_under(path):
            if value is not None:
                yield from _leaves(value, path)
        else:
            known = _known_under(prefix)
            raise InvalidArgument(path, f"unknown option; known: {sorted(known) if prefix == 'options' else known}")


def _gripper(preset: str | None, geometry: Mapping[str, Any]) -> GripperGeometry:
    try:
        base = gripper_preset(preset or DEFAULT_GRIPPER)
    except InvalidArgument as exc:
        raise InvalidArgument("options.gripper.preset", exc.message) from None
    if not geometry:
        return base
    overrides: dict[str, Any] = {k: (v if k == "name" else float(v)) for k, v in geometry.items()}
    overrides.setdefault("name", f"{base.name}+custom")
    return dataclasses.replace(base, **overrides)


def plan_options_from_wire(
    options: Mapping[str, Any] | None,
    *,
    frame: str | None = None,
    camera_pose: Transform | None = None,
    target: Target | None = None,
) -> PlanOptions:
    """Apply the set options (keyed by the graspd.v1 field names) over the
    ``service.core.params`` defaults, then validate; errors name the request path."""
    values: dict[str, Any] = {}  # attribute path -> value
    preset: str | None = None
    for wire, value in _leaves(options or {}):
        if wire == "options.gripper.preset":
            preset = value
            continue
        attribute = WIRE_TO_PARAMS[wire]
        assert attribute is not None, wire
        convert = _CONVERT.get(wire)
        values[attribute] = convert(value, wire) if convert is not None else value

    sections: dict[str, dict[str, Any]] = {name: {} for name in (*_SECTION_TYPES, "gripper")}
    kwargs: dict[str, Any] = {}
    for attribute, value in values.items():
        head, _, rest = attribute.partition(".")
        if rest:
            sections[head][rest] = value
        else:
            kwargs[head] = value
    kwargs.update({name: cls(**sections[name]) for name, cls in _SECTION_TYPES.items()})
    kwargs["gripper"] = _gripper(preset, sections["gripper"])
    if frame:
        kwargs["frame"] = frame
    if camera_pose is not None:
        kwargs["camera_pose"] = camera_pose
    if target is not None:
        kwargs["target"] = target
    plan_options = PlanOptions(**kwargs)
    try:
        # the geometry first: a request with several bad options hears of its gripper before the rest
        plan_options.gripper.validate()
        plan_options.validate()
    except InvalidArgument as exc:
        raise wire_error(exc) from None
    return plan_options


# graspd.v1.PlanRequest -> domain --------------------------------------------------
def _message_to_mapping(message: Message) -> dict[str, Any]:
    """Only the fields the client set; Vec3 -> (x, y, z), Quaternion -> (x, y, z, w)."""
    out: dict[str, Any] = {}
    for field, value in message.ListFields():
        if _is_map(field):
            out[field.name] = dict(value)  # map<string, double> (ordering.class_scores)
        elif field.is_repeated:
            out[field.name] = list(value)
        elif field.message_type is not None:
            name = field.message_type.full_name
            if name == _VEC3:
                out[field.name] = (value.x, value.y, value.z)
            elif name == _QUAT:
                out[field.name] = (value.x, value.y, value.z, value.w)
            else:
                out[field.name] = _message_to_mapping(value)
        else:
            out[field.name] = value
    return out


def request_to_domain(request: pb.PlanRequest) -> tuple[np.ndarray, np.ndarray | None, PlanOptions]:
    """Decode and validate: (points (N, 3) float32, rgb (N, 3) uint8 or None, options)."""
    if not request.HasField("cloud"):
        raise InvalidArgument("cloud", "required (a PointCloud with points or depth)")
    cloud = request.cloud
    camera_pose = None
    if cloud.HasField("camera_pose"):
        pose = cloud.camera_pose
        position = (pose.position.x, pose.position.y, pose.position.z)
        orientation = (
            (pose.orientation.x, pose.orientation.y, pose.orientation.z, pose.orientation.w)
            if pose.HasField("orientation")
            else None
        )
        camera_pose = camera_pose_from_wire(position, orientation)
    frame = cloud.frame if cloud.HasField("frame") else None
    if cloud.HasField("depth"):
        if cloud.points or cloud.rgb:
            raise InvalidArgument("cloud", "give points or depth, not both (colour for depth goes in cloud.depth.rgb)")
        decoded = cloud_from_depth(depth_image_from_wire(_message_to_mapping(cloud.depth)), frame, camera_pose)
    else:
        points = points_from_bytes(cloud.points, "cloud.points")
        decoded = CloudInput(points, rgb_from_bytes(cloud.rgb, len(points), "cloud.rgb"), frame, camera_pose)
    target = target_from_wire(_message_to_mapping(request.target), decoded) if request.HasField("target") else None
    options = plan_options_from_wire(
        _message_to_mapping(request.options), frame=decoded.frame, camera_pose=decoded.camera_pose, target=target
    )
    return decoded.points, decoded.rgb, options


# Plan -> graspd.v1.PlanResponse ---------------------------------------------------
def _vec3_message(values: Any) -> pb.Vec3:
    x, y, z = values
    return pb.Vec3(x=float(x), y=float(y), z=float(z))


def _quat_message(values: Any) -> pb.Quaternion:
    x, y, z, w = values
    return pb.Quaternion(x=float(x), y=float(y), z=float(z), w=float(w))


def _security(obj: SceneObject) -> pb.SecurityScore | None:
    s = obj.security
    if s is None:
        return None  # unset: the order stage did not run
    return pb.SecurityScore(relation=float(s.relation), shape=float(s.shape), size=float(s.size), total=float(s.total))


def _scene_object(obj: SceneObject, box_quat_xyzw: list[float]) -> pb.SceneObject:
    rotation = np.asarray(obj.box.rotation, dtype=float)
    return pb.SceneObject(
        id=int(obj.id),
        point_count=int(obj.point_count),
        centroid=_vec3_message(obj.centroid),
        box=pb.OrientedBox(
            center=_vec3_message(obj.box.center),
            orientation=_quat_message(box_quat_xyzw),
            rotation=rotation.reshape(9).tolist(),
            extent=_vec3_message(obj.box.extent),
        ),
        support_height=float(obj.support_height),
        top_height=float(obj.top_height),
        shape_class=obj.shape_class,
        shape_confidence=float(obj.shape_confidence),
        shape_probabilities={k: float(v) for k, v in obj.shape_probabilities.items()},
        size_class=obj.size_class,
        relations=[
            pb.Relation(other_id=int(r.other_id), kind=r.kind, probability=float(r.probability)) for r in obj.relations
        ],
        order_set=obj.order_set,
        security=_security(obj),
        pick_order=int(obj.pick_order),
        declined=obj.declined,
        decline_code=obj.decline_code,
    )


def plan_to_response(result: Plan) -> pb.PlanResponse:
    """The one encoding of a ``Plan``: gRPC sends this message, REST its ProtoJSON."""
    response = pb.PlanResponse(frame=result.frame, pick_order=[int(i) for i in result.pick_order])
    if result.objects:  # one scipy call for every box: it costs more per call than per matrix
        box_quats = Rotation.from_matrix(np.stack([obj.box.rotation for obj in result.objects])).as_quat().tolist()
        response.objects.extend(_scene_object(obj, q) for obj, q in zip(result.objects, box_quats, strict=True))
    a, b, c, d = (float(v) for v in result.support_plane)
    response.support_plane.CopyFrom(pb.Plane(a=a, b=b, c=c, d=d))
    pick_of = {int(obj.id): int(obj.pick_order) for obj in result.objects}
    grasps = result.grasps
    # Each column to Python numbers once: per-grasp numpy indexing cost more than the messages.
    rotations = grasps.rotation_matrices
    positions, quats, flat_rotations = (
        grasps.positions.tolist(),
        grasps.quats_xyzw.tolist(),
        rotations.reshape(-1, 9).tolist(),
    )
    approaches, closings = rotations[:, :, 0].tolist(), rotations[:, :, 1].tolist()
    widths, depths, scores, p_success, mu_min = (
        grasps.widths.tolist(),
        grasps.depths.tolist(),
        grasps.scores.tolist(),
        grasps.p_success.tolist(),
        grasps.mu_min.tolist(),
    )
    quality_classes, object_ids = grasps.quality_classes.tolist(), grasps.object_ids.tolist()
    metrics, contacts = grasps.metrics.tolist(), grasps.contacts.tolist()
    learned_classes, probabilities = grasps.learned_classes.tolist(), grasps.class_probabilities.tolist()
    for i in range(len(grasps)):
        response.grasps.append(
            pb.Grasp(
                position=_vec3_message(positions[i]),
                orientation=_quat_message(quats[i]),
                rotation=flat_rotations[i],
                approach=_vec3_message(approaches[i]),
                closing=_vec3_message(closings[i]),
                width=widths[i],
                depth=depths[i],
                score=scores[i],
                p_success=p_success[i],
                quality_class=quality_classes[i],
                mu_min=mu_min[i],
                metrics=dict(zip(METRIC_NAMES, metrics[i], strict=True)),
                object_id=object_ids[i],
                contacts=[_vec3_message(p) for p in contacts[i]],
                pick=pick_of.get(object_ids[i], -1),
                learned_class=learned_classes[i],
                class_probabilities=probabilities[i] if learned_classes[i] > 0 else [],
            )
        )
    for key, ms in result.timings_ms.items():
        response.timings_ms[key] = float(ms)
    for key, count in result.counts.items():
        response.counts[key] = int(count)
    for key, version in result.versions.items():
        response.versions[key] = str(version)
    response.warnings.extend(pb.PlanWarning(code=w.code, message=w.message) for w in result.warnings)
    if result.target_object_id is not None:
        response.target_object_id = int(result.target_object_id)
    return response


__all__ = [
    "OPTION_PATHS",
    "PARAMS_TO_WIRE",
    "SERVER_ONLY",
    "WIRE_TO_PARAMS",
    "CloudInput",
    "camera_pose_from_wire",
    "cloud_from_depth",
    "depth_image_from_wire",
    "field_at",
    "option_default",
    "plan_options_from_wire",
    "plan_to_response",
    "request_to_domain",
    "target_from_wire",
    "wire_error",
    "wire_path",
]
