"""proto <-> domain: ``graspd.v1.PlanRequest`` -> points + ``PlanOptions``; ``Plan`` -> ``PlanResponse``.

The only module that touches protobuf messages besides the generated code.
"""

from __future__ import annotations

from typing import Any

import numpy as np
from google.protobuf.message import Message
from scipy.spatial.transform import Rotation

from service.core.cloud_io import points_from_bytes, rgb_from_bytes
from service.core.errors import InvalidArgument
from service.core.params import METRIC_NAMES, PlanOptions
from service.core.results import Plan
from service.proto import graspd_pb2 as pb
from service.serving.wire_options import camera_pose_from_wire, plan_options_from_wire

_VEC3 = "graspd.v1.Vec3"
_QUAT = "graspd.v1.Quaternion"


def _message_to_mapping(message: Message) -> dict[str, Any]:
    """Only the fields the client set; Vec3 -> (x, y, z), Quaternion -> (x, y, z, w)."""
    out: dict[str, Any] = {}
    for descriptor, value in message.ListFields():
        if descriptor.message_type is not None and descriptor.message_type.GetOptions().map_entry:
            out[descriptor.name] = dict(value)  # map<string, double> (ordering.class_scores)
        elif descriptor.message_type is not None and not _is_repeated(descriptor):
            name = descriptor.message_type.full_name
            if name == _VEC3:
                out[descriptor.name] = (value.x, value.y, value.z)
            elif name == _QUAT:
                out[descriptor.name] = (value.x, value.y, value.z, value.w)
            else:
                out[descriptor.name] = _message_to_mapping(value)
        elif _is_repeated(descriptor):
            out[descriptor.name] = list(value)
        else:
            out[descriptor.name] = value
    return out


def _is_repeated(descriptor) -> bool:
    # protobuf >= 5.x: ``is_repeated``; older: ``label``.
    flag = getattr(descriptor, "is_repeated", None)
    if flag is not None:
        return bool(flag)
    return descriptor.label == descriptor.LABEL_REPEATED


def request_to_domain(request: pb.PlanRequest) -> tuple[np.ndarray, np.ndarray | None, PlanOptions]:
    """Decode and validate: (points (N, 3) float32, rgb (N, 3) uint8 or None, options)."""
    if not request.HasField("cloud"):
        raise InvalidArgument("cloud", "required (a PointCloud with points)")
    cloud = request.cloud
    points = points_from_bytes(cloud.points, "cloud.points")
    rgb = rgb_from_bytes(cloud.rgb, len(points), "cloud.rgb")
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
    options = plan_options_from_wire(_message_to_mapping(request.options), frame=frame, camera_pose=camera_pose)
    return points, rgb, options


def _vec3(values) -> pb.Vec3:
    x, y, z = (float(v) for v in values)
    return pb.Vec3(x=x, y=y, z=z)


def _quat(values) -> pb.Quaternion:
    x, y, z, w = (float(v) for v in values)
    return pb.Quaternion(x=x, y=y, z=z, w=w)


def _quat_from_matrix(matrix: np.ndarray) -> np.ndarray:

    return Rotation.from_matrix(matrix).as_quat()


def _security(obj) -> pb.SecurityScore | None:
    if obj.security is None:
        return None
    s = obj.security
    return pb.SecurityScore(relation=float(s.relation), shape=float(s.shape), size=float(s.size), total=float(s.total))


def plan_to_response(result: Plan) -> pb.PlanResponse:
    response = pb.PlanResponse(frame=result.frame, pick_order=[int(i) for i in result.pick_order])
    pick_of = {int(obj.id): int(obj.pick_order) for obj in result.objects}
    for obj in result.objects:
        response.objects.append(
            pb.SceneObject(
                id=int(obj.id),
                point_count=int(obj.point_count),
                centroid=_vec3(obj.centroid),
                box=pb.OrientedBox(
                    center=_vec3(obj.box.center),
                    orientation=_quat(_quat_from_matrix(obj.box.rotation)),
                    rotation=np.asarray(obj.box.rotation, dtype=float).reshape(9).tolist(),
                    extent=_vec3(obj.box.extent),
                ),
                support_height=float(obj.support_height),
                top_height=float(obj.top_height),
                shape_class=obj.shape_class,
                shape_confidence=float(obj.shape_confidence),
                shape_probabilities={k: float(v) for k, v in obj.shape_probabilities.items()},
                size_class=obj.size_class,
                relations=[
                    pb.Relation(other_id=int(r.other_id), kind=r.kind, probability=float(r.probability))
                    for r in obj.relations
                ],
                order_set=obj.order_set,
                security=_security(obj),
                pick_order=int(obj.pick_order),
            )
        )
    a, b, c, d = (float(v) for v in result.support_plane)
    response.support_plane.CopyFrom(pb.Plane(a=a, b=b, c=c, d=d))
    grasps = result.grasps
    quats = grasps.quats_xyzw
    for i in range(len(grasps)):
        rotation = grasps.rotation_matrices[i]
        response.grasps.append(
            pb.Grasp(
                position=_vec3(grasps.positions[i]),
                orientation=_quat(quats[i]),
                rotation=rotation.reshape(9).tolist(),
                approach=_vec3(rotation[:, 0]),
                closing=_vec3(rotation[:, 1]),
                width=float(grasps.widths[i]),
                depth=float(grasps.depths[i]),
                score=float(grasps.scores[i]),
                quality_class=int(grasps.quality_classes[i]),
                mu_min=float(grasps.mu_min[i]),
                metrics={name: float(v) for name, v in zip(METRIC_NAMES, grasps.metrics[i])},
                object_id=int(grasps.object_ids[i]),
                contacts=[_vec3(p) for p in grasps.contacts[i]],
                pick=pick_of.get(int(grasps.object_ids[i]), -1),
                learned_class=int(grasps.learned_classes[i]),
                class_probabilities=grasps.class_probabilities[i].tolist() if grasps.learned_classes[i] > 0 else [],
            )
        )
    for key, value in result.timings_ms.items():
        response.timings_ms[key] = float(value)
    for key, value in result.counts.items():
        response.counts[key] = int(value)
    for key, value in result.versions.items():
        response.versions[key] = str(value)
    return response
