"""The wire contract against the code: the proto, the REST schema, the option table and the params.

- every option of ``graspd.v1`` maps onto a ``PlanOptions`` attribute through
  ``service.serving.wire.OPTION_PATHS``, and every attribute has an option (or is
  listed server-only);
- every "default X" the proto comments and the REST schema state is the default the
  code uses;
- a validator's error names the attribute, and the wire names the request path;
- the REST response is the ProtoJSON of the gRPC response, and the REST response
  models document it field for field.
"""

from __future__ import annotations

import dataclasses
import json
import math
import re
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from google.protobuf import json_format
from google.protobuf.descriptor import Descriptor, FieldDescriptor
from loopback import table_scene

from service.core.errors import InvalidArgument
from service.core.grasp import LEARNED_CLASSES
from service.core.gripper import DEFAULT_GRIPPER, gripper_preset
from service.core.params import Limits, PlanOptions, ScoreParams, Target, Workspace
from service.core.transform import Transform
from service.pipeline.run import plan
from service.proto import graspd_pb2 as pb
from service.runtime.model_slots import default_selection, load_models
from service.serving import wire
from service.serving.dataplane import Planner
from service.serving.metrics import Metrics
from service.serving.rest import schema as rest_schema
from service.serving.rest.app import create_app
from service.serving.settings import Settings

PROTO = Path(__file__).resolve().parent.parent / "proto" / "graspd" / "v1" / "graspd.proto"
# Options whose default is the chosen preset's value, so no comment can state one number.
PRESET_DEPENDENT = "options.gripper.geometry."
_NUMBER = r"-?\d+(?:\.\d+)?(?:e-?\d+)?"
MESSAGES: dict[str, Descriptor] = dict(pb.DESCRIPTOR.message_types_by_name)


# The proto text: comments per field ---------------------------------------------------
def proto_field_comments(text: str) -> dict[tuple[str, str], str]:
    """(message, field) -> its leading comment block and trailing comment, joined."""
    comments: dict[tuple[str, str], str] = {}
    message = ""
    pending: list[str] = []
    field_line = re.compile(
        r"^\s*(?:optional\s+|repeated\s+)?(?:map<[^>]*>|[\w.]+)\s+(\w+)\s*=\s*\d+\s*;\s*(?://\s?(.*))?$"
    )
    for line in text.splitlines():
        opened = re.match(r"^\s*message\s+(\w+)\s*\{", line)
        comment = re.match(r"^\s*//\s?(.*)$", line)
        field = field_line.match(line)
        if opened:
            message, pending = opened.group(1), []
        elif comment:
            pending.append(comment.group(1).strip())
        elif field and message:
            comments[(message, field.group(1))] = " ".join([*pending, (field.group(2) or "").strip()]).strip()
            pending = []
        else:
            pending = []
    return comments


def stated_defaults(comment: str) -> list[str]:
    """Every "default X" in a comment or description; X runs to the next ';' or the end (less a full stop)."""
    return [m.strip() for m in re.findall(r"\bdefault\s+([^;]+?)\.?\s*(?=;|$)", comment)]


def parse_default(text: str) -> Any:
    if re.fullmatch(r'"[^"]*"', text):
        return text[1:-1]
    if text in ("true", "false"):
        return text == "true"
    pairs = re.findall(rf"([a-z_]+) ({_NUMBER})", text)
    if pairs and ", ".join(f"{k} {v}" for k, v in pairs) == text:
        return {k: float(v) for k, v in pairs}
    if re.fullmatch(rf"{_NUMBER}(?:, {_NUMBER})*", text):
        numbers = tuple(float(v) for v in text.split(", "))
        return numbers[0] if len(numbers) == 1 else numbers
    raise AssertionError(f"cannot read the default {text!r}")


def code_default(wire_path: str) -> Any:
    """What the server uses for an unset option: the table's attribute on ``PlanOptions()``."""
    if wire_path == "options.gripper.preset":
        assert gripper_preset(DEFAULT_GRIPPER) == PlanOptions().gripper
        return DEFAULT_GRIPPER
    value: Any = PlanOptions()
    attribute = wire.WIRE_TO_PARAMS[wire_path]
    assert attribute is not None
    for name in attribute.split("."):
        value = getattr(value, name)
    return value


def same_default(stated: Any, code: Any) -> bool:
    if isinstance(code, str | bool) or code is None:
        return type(stated) is type(code) and stated == code
    if isinstance(code, dict):
        return isinstance(stated, dict) and stated == {k: float(v) for k, v in code.items()}
    if isinstance(code, tuple):
        return isinstance(stated, tuple) and stated == tuple(float(v) for v in code)
    return isinstance(stated, float) and stated == float(code)


def option_leaves() -> list[str]:
    """Every option the request can set, as request paths, walked from the descriptors."""
    leaves: list[str] = []

    def walk(message: Descriptor, prefix: str) -> None:
        for field in message.fields:
            path = f"{prefix}.{field.name}"
            if path in wire.WIRE_TO_PARAMS:
                leaves.append(path)
            else:
                assert field.message_type is not None and not field.is_repeated, (
                    f"{path} is in graspd.v1 but not in service.serving.wire.OPTION_PATHS"
                )
                walk(field.message_type, path)

    walk(MESSAGES["PlanOptions"], "options")
    return ["cloud.frame", "cloud.camera_pose", "target", *leaves]


def params_leaves() -> list[str]:
    """Every ``PlanOptions`` attribute path; a params section is walked into, unless the
    table maps it whole."""
    leaves: list[str] = []

    def walk(value: Any, prefix: str) -> None:
        for field in dataclasses.fields(value):
            path = f"{prefix}{field.name}"
            child = getattr(value, field.name)
            if dataclasses.is_dataclass(child) and path not in wire.PARAMS_TO_WIRE:
                walk(child, f"{path}.")
            else:
                leaves.append(path)

    walk(PlanOptions(), "")
    return leaves


# Option table <-> proto <-> params ---------------------------------------------------
def test_every_proto_option_maps_onto_a_params_attribute() -> None:
    leaves = option_leaves()
    assert sorted(leaves) == sorted(wire.WIRE_TO_PARAMS), "a table row names no graspd.v1 option"
    for path in leaves:
        attribute = wire.WIRE_TO_PARAMS[path]
        wire.field_at(path)  # a real graspd.v1 field
        if attribute is None:
            assert path == "options.gripper.preset", f"{path} sets no PlanOptions attribute"
            continue
        value: Any = PlanOptions()
        for name in attribute.split("."):
            assert hasattr(value, name), f"{path} -> {attribute}: no such PlanOptions attribute"
            value = getattr(value, name)


def test_every_params_attribute_has_a_wire_option_or_is_server_only() -> None:
    leaves = params_leaves()
    assert set(leaves) >= wire.SERVER_ONLY, "SERVER_ONLY names an attribute PlanOptions does not have"
    assert not wire.SERVER_ONLY & set(wire.PARAMS_TO_WIRE), "a server-only attribute has a wire option too"
    missing = [path for path in leaves if path not in wire.PARAMS_TO_WIRE and path not in wire.SERVER_ONLY]
    assert not missing, f"PlanOptions attributes no request can set (map them or list them in SERVER_ONLY): {missing}"


# Defaults ----------------------------------------------------------------------------
def test_the_proto_comments_state_the_defaults_the_code_uses() -> None:
    comments = proto_field_comments(PROTO.read_text())
    for path in option_leaves():
        field = wire.field_at(path)
        assert field.containing_type is not None
        comment = comments[(field.containing_type.name, field.name)]
        code = code_default(path)
        stated = stated_defaults(comment)
        for text in stated:
            assert same_default(parse_default(text), code), f"{path}: the proto says default {text}, the code {code!r}"
        if code is not None and not path.startswith(PRESET_DEPENDENT):
            assert stated, f"{path}: its proto comment states no default (the code's is {code!r})"
        # one way to say it, so none escapes this check
        assert not re.search(r"\b(?:unset|empty)\s*=\s*[\"\d]", comment), f"{path}: say 'default X': {comment!r}"


@pytest.fixture(scope="module")
def schemas() -> dict[str, Any]:
    """The components of the OpenAPI document ``/openapi.json`` serves (nothing planned, no warm-up)."""
    return create_app(Settings(), Planner(Limits(), Metrics())).openapi()["components"]["schemas"]


def _resolve(schema: dict[str, Any], schemas: dict[str, Any]) -> dict[str, Any]:
    """A property's schema -> the object schema it refers to (through ``X | None`` and ``$ref``)."""
    for branch in schema.get("anyOf", [schema]):
        if "$ref" in branch:
            return schemas[branch["$ref"].rsplit("/", 1)[-1]]
    return schema


def _rest_property(path: str, schemas: dict[str, Any]) -> dict[str, Any]:
    node, names = schemas["PlanRequest"], path.split(".")
    for name in names[:-1]:
        node = _resolve(node["properties"][name], schemas)
    return node["properties"][names[-1]]


def test_the_rest_schema_states_the_defaults_the_code_uses(schemas: dict[str, Any]) -> None:
    for path in option_leaves():
        prop = _rest_property(path, schemas)
        code = code_default(path)
        assert prop.get("default") is None, f"{path}: the REST default must be unset (null), the server fills it"
        stated = stated_defaults(prop.get("description", ""))
        for text in stated:
            assert same_default(parse_default(text), code), f"{path}: REST says default {text}, the code {code!r}"
        if code is not None and not path.startswith(PRESET_DEPENDENT):
            assert len(stated) == 1, f"{path}: its REST description states no default (the code's is {code!r})"


def test_max_grasps_default_is_the_code_default(schemas: dict[str, Any]) -> None:
    """The drift this file was written for: the proto and the REST docs said 20, the code is 50."""
    comments = proto_field_comments(PROTO.read_text())
    assert stated_defaults(comments[("PlanOptions", "max_grasps")]) == ["50"] == [str(PlanOptions().score.max_grasps)]
    description = _rest_property("options.max_grasps", schemas)["description"]
    assert description.endswith(f"default {PlanOptions().score.max_grasps}")


def test_min_p_success_defaults_to_the_calibrations_and_says_so(schemas: dict[str, Any]) -> None:
    """The one option whose default is not a number in params: the loaded calibration's, 0 = off without one."""
    assert code_default("options.decline.min_p_success") is None
    comment = proto_field_comments(PROTO.read_text())[("DeclineOptions", "min_p_success")]
    description = _rest_property("options.decline.min_p_success", schemas)["description"]
    for text in (comment, description):
        assert "unset: the calibration's default_min_p_success" in text.lower(), text
        assert "0 = off" in text and "[0, 1]" in text, text


# Validation errors: attribute path in the core, request path on the wire -------------------
_BAD = {
    "frame": "x" * 200,
    "segment.method": "kmeans",
    "score.scorer": "best",
    "filter.workspace": Workspace((0.0, 0.0, 0.0), (1.0, -1.0, 1.0)),
    "sample.reachable_box": Workspace((0.0, 0.0, 0.0), (1.0, 1.0, -1.0)),
    "sample.approach_axis": (0.0, 0.0, 0.0),
    "order.class_scores": {"sphere": 0.5},
    "seed": -1,
    "target": Target(),  # neither point nor object_id
    "camera_pose": Transform(translation=np.array([np.nan, 0.0, 0.0])),
}
_UNCHECKED = {
    "gripper.name",
    "sample.complete_hidden_sides",
    "decline.check_width",
}  # every value of their type is valid


def _with(options: Any, path: str, value: Any) -> Any:
    head, _, rest = path.partition(".")
    inner = _with(getattr(options, head), rest, value) if rest else value
    return dataclasses.replace(options, **{head: inner})


def _bad_value(path: str, default: Any) -> Any:
    if path in _BAD:
        return _BAD[path]
    if isinstance(default, tuple):
        return (math.nan,) * len(default)
    return math.nan


@pytest.mark.parametrize("attribute", [p for p in params_leaves() if p not in _UNCHECKED])
def test_a_validation_error_names_the_attribute_and_the_wire_the_request_path(attribute: str) -> None:
    default: Any = PlanOptions()
    for name in attribute.split("."):
        default = getattr(default, name)
    options = _with(PlanOptions(), attribute, _bad_value(attribute, default))
    with pytest.raises(InvalidArgument) as error:
        options.validate()
    assert error.value.field == attribute or error.value.field.startswith(f"{attribute}."), error.value
    translated = wire.wire_error(error.value)
    assert translated.field.startswith(wire.PARAMS_TO_WIRE[attribute]), translated
    assert translated.message == error.value.message


# The same bad option on both wires: the field and message clients have always read.
WIRE_ERRORS = [
    ({"segmentation": {"plane_distance": 0.5}}, "options.segmentation.plane_distance", "must be in (0.0, 0.1]"),
    ({"segmentation": {"method": "kmeans"}}, "options.segmentation.method", "must be 'convexity' or 'dbscan'"),
    ({"metric_weights": [1, 1, 1, 1, -1]}, "options.metric_weights", "must be 5 non-negative numbers"),
    ({"friction_grid": [0.5, 0.2]}, "options.friction_grid", "must be strictly increasing"),
    ({"voxel_size": 0.5}, "options.voxel_size", "must be in [0.0, 0.1]"),
    ({"voxel_size": 1e-6}, "options.voxel_size", "must be 0 (no downsampling) or in [0.001, 0.1]"),
    ({"grasps_per_object": 0}, "options.grasps_per_object", "must be in [1, 1000]"),
    ({"max_grasps": 100000}, "options.max_grasps", "must be in [1, 10000]"),
    ({"scorer": "best"}, "options.scorer", "must be one of ['analytic', 'learned', 'combined', 'success']"),
    ({"filter": {"outlier_radius": 0.0}}, "options.filter.outlier_radius", "must be in (0.0, 0.2]"),
    ({"sampling": {"orientations": 0}}, "options.sampling.orientations", "must be in [1, 64]"),
    ({"scoring": {"nms_angle_deg": 200}}, "options.scoring.nms_angle_deg", "must be in [0.0, 180.0]"),
    ({"ordering": {"class_scores": {"sphere": 0.5}}}, "options.ordering.class_scores.sphere", "unknown class"),
    ({"ordering": {"small_max_extent": 0.2}}, "options.ordering.medium_max_extent", "must be >= small_max_extent"),
    ({"decline": {"min_p_success": 1.5}}, "options.decline.min_p_success", "must be in [0.0, 1.0], got 1.5"),
    ({"decline": {"min_p_success": -0.1}}, "options.decline.min_p_success", "must be in [0.0, 1.0], got -0.1"),
    ({"gripper": {"preset": "robotiq_9000"}}, "options.gripper.preset", "unknown gripper 'robotiq_9000'"),
    ({"gripper": {"geometry": {"min_width": 0.2}}}, "options.gripper.geometry.min_width", "must be < max_width"),
    (
        {"workspace": {"lower": {"x": 0, "y": 0, "z": 0}, "upper": {"x": 1, "y": -1, "z": 1}}},
        "options.workspace",
        "lower ",  # then lower and upper, "must be < upper" and "on every axis"
    ),
    (
        {"sampling": {"max_approach_angle_deg": 181}},
        "options.sampling.max_approach_angle_deg",
        "must be in [0.0, 180.0]",
    ),
    (
        {"sampling": {"approach_axis": {"x": 0, "y": 0, "z": 0}}},
        "options.sampling.approach_axis",
        "must be 3 finite numbers, not all zero",
    ),
    (
        {"sampling": {"reachable_box": {"lower": {"x": 0, "y": 0, "z": 1}, "upper": {"x": 1, "y": 1, "z": 0}}}},
        "options.sampling.reachable_box",
        "lower [0.0, 0.0, 1.0] must be < upper [1.0, 1.0, 0.0] on every axis",
    ),
]


@pytest.mark.parametrize("options, field, message", WIRE_ERRORS, ids=[case[1] for case in WIRE_ERRORS])
def test_both_wires_name_the_request_path(options: dict[str, Any], field: str, message: str) -> None:
    points = table_scene().astype("<f4")
    request = pb.PlanRequest(cloud=pb.PointCloud(points=points.tobytes()))
    json_format.ParseDict(options, request.options)
    rest = rest_schema.PlanRequest.model_validate({"cloud": {"points": points[:10].tolist()}, "options": options})
    errors = []
    for decode in (
        lambda: wire.request_to_domain(request),
        lambda: rest_schema.request_to_domain(rest, max_list_points=10),
    ):
        with pytest.raises(InvalidArgument) as error:
            decode()
        errors.append((error.value.field, error.value.message))
    assert errors[0] == errors[1], errors
    assert errors[0][0] == field and errors[0][1].startswith(message), errors[0]


def test_the_cloud_frame_error_keeps_its_request_path() -> None:
    rest = rest_schema.PlanRequest.model_validate({"cloud": {"points": [[0, 0, 0]], "frame": "x" * 200}})
    with pytest.raises(InvalidArgument) as error:
        rest_schema.request_to_domain(rest, max_list_points=10)
    assert error.value.field == "cloud.frame"


def test_paths_outside_the_table_pass_as_they_are() -> None:
    for field in ("cloud.points", "options.scorer", "options.workspace", "body", ""):
        assert wire.wire_path(field) == field


# The response: one encoding, documented field for field ------------------------------------
_JSON_TYPES = {
    FieldDescriptor.CPPTYPE_DOUBLE: "number",
    FieldDescriptor.CPPTYPE_FLOAT: "number",
    FieldDescriptor.CPPTYPE_INT32: "integer",
    FieldDescriptor.CPPTYPE_UINT32: "integer",
    FieldDescriptor.CPPTYPE_BOOL: "boolean",
    FieldDescriptor.CPPTYPE_STRING: "string",
    FieldDescriptor.CPPTYPE_ENUM: "string",  # ProtoJSON writes an enum's value name
}
_INT64 = {FieldDescriptor.CPPTYPE_INT64, FieldDescriptor.CPPTYPE_UINT64}
# Message fields plan_to_response may leave unset, so absent from the JSON.
MAY_BE_ABSENT = {("graspd.v1.SceneObject", "security"), ("graspd.v1.PlanResponse", "target_object_id")}


def _check_model(message: Descriptor, schema: dict[str, Any], defs: dict[str, Any], seen: set[str]) -> None:
    name = message.full_name
    if name in seen:
        return
    seen.add(name)
    props = schema["properties"]
    assert set(props) == {f.name for f in message.fields}, f"{name} vs {schema.get('title')}"
    required = {f.name for f in message.fields if (name, f.name) not in MAY_BE_ABSENT}
    assert set(schema.get("required", [])) == required, f"{name}: required {schema.get('required')}"
    for field in message.fields:
        where = f"{name}.{field.name}"
        prop = props[field.name]
        assert field.cpp_type not in _INT64, f"{where}: ProtoJSON writes 64-bit integers as strings; use int32"
        if (name, field.name) in MAY_BE_ABSENT:
            branches = prop["anyOf"]
            assert {"type": "null"} in branches and len(branches) == 2, where
            prop = next(b for b in branches if b != {"type": "null"})
        if field.message_type is not None and field.message_type.GetOptions().map_entry:
            value = field.message_type.fields_by_name["value"]
            assert prop["type"] == "object", where
            assert prop["additionalProperties"]["type"] == _JSON_TYPES[value.cpp_type], where
        elif field.is_repeated:
            assert prop["type"] == "array", where
            items = prop["items"]
            if field.message_type is not None:
                _check_model(field.message_type, _resolve(items, defs), defs, seen)
            else:
                assert items["type"] == _JSON_TYPES[field.cpp_type], where
        elif field.message_type is not None:
            assert "$ref" in prop, where
            _check_model(field.message_type, _resolve(prop, defs), defs, seen)
        else:
            assert prop["type"] == _JSON_TYPES[field.cpp_type], where


def test_the_rest_response_models_document_the_proto_field_for_field(schemas: dict[str, Any]) -> None:
    seen: set[str] = set()
    _check_model(MESSAGES["PlanResponse"], schemas["PlanResponse"], schemas, seen)
    assert "graspd.v1.SecurityScore" in seen and "graspd.v1.Relation" in seen


# The request: proto3 leaves every field optional; REST insists on these.
REST_REQUIRED = {
    ("graspd.v1.PlanRequest", "cloud"),  # with points or depth: request_to_domain says which is missing
    ("graspd.v1.Workspace", "lower"),
    ("graspd.v1.Workspace", "upper"),
    ("graspd.v1.DepthImage", "data"),
    ("graspd.v1.DepthImage", "encoding"),
    ("graspd.v1.DepthImage", "intrinsics"),
    *(("graspd.v1.Intrinsics", name) for name in ("fx", "fy", "cx", "cy", "width", "height")),
    ("graspd.v1.Pixel", "u"),
    ("graspd.v1.Pixel", "v"),
}
# REST forms beyond ProtoJSON's: cloud.points also takes a nested list of [x, y, z].
REST_EXTRA_FORMS = {("graspd.v1.PointCloud", "points")}
_REQUEST_JSON_TYPES = {
    **_JSON_TYPES,
    FieldDescriptor.CPPTYPE_INT64: "integer",
    FieldDescriptor.CPPTYPE_UINT64: "integer",
}


def _check_request_model(message: Descriptor, schema: dict[str, Any], schemas: dict[str, Any], seen: set[str]) -> None:
    name = message.full_name
    if name in seen:
        return
    seen.add(name)
    props = schema["properties"]
    assert set(props) == {f.name for f in message.fields}, f"{name} vs {schema.get('title')}"
    required = {f.name for f in message.fields if (name, f.name) in REST_REQUIRED}
    assert set(schema.get("required", [])) == required, f"{name}: required {schema.get('required')}"
    for field in message.fields:
        where = f"{name}.{field.name}"
        branches = [b for b in props[field.name].get("anyOf", [props[field.name]]) if b != {"type": "null"}]
        if (name, field.name) in REST_EXTRA_FORMS:
            assert {"type": "string"} in branches, where
            continue
        assert len(branches) == 1, where
        prop = branches[0]
        if field.message_type is not None and field.message_type.GetOptions().map_entry:
            value = field.message_type.fields_by_name["value"]
            assert prop["type"] == "object", where
            assert prop["additionalProperties"]["type"] == _REQUEST_JSON_TYPES[value.cpp_type], where
        elif field.is_repeated:
            assert prop["type"] == "array" and field.message_type is None, where
            assert prop["items"]["type"] == _REQUEST_JSON_TYPES[field.cpp_type], where
        elif field.message_type is not None:
            assert "$ref" in prop, where
            _check_request_model(field.message_type, _resolve(prop, schemas), schemas, seen)
        else:
            assert prop["type"] == _REQUEST_JSON_TYPES[field.cpp_type], where  # bytes: base64 string


def test_the_rest_request_models_mirror_the_proto_field_for_field(schemas: dict[str, Any]) -> None:
    seen: set[str] = set()
    _check_request_model(MESSAGES["PlanRequest"], schemas["PlanRequest"], schemas, seen)
    assert "graspd.v1.GripperGeometry" in seen and "graspd.v1.OrderingOptions" in seen


@pytest.fixture(scope="module")
def plans() -> dict[str, Any]:
    """A plan with every model (objects ordered, learned classes) and one with none (no security)."""
    points = table_scene()
    models = load_models(default_selection())
    return {
        "models": plan(points, PlanOptions(score=ScoreParams(scorer="combined")), models=models),
        "no_models": plan(points),
    }


@pytest.mark.parametrize("case", ["models", "no_models"])
def test_the_rest_json_is_the_protojson_of_the_grpc_response(plans: dict[str, Any], case: str) -> None:
    result = plans[case]
    response = wire.plan_to_response(result)
    rest = rest_schema.plan_to_rest(result)
    rest_schema.PlanResponse.model_validate(rest)
    json.dumps(rest, allow_nan=False)  # plain JSON, as the REST transport sends it
    assert json_format.ParseDict(rest, pb.PlanResponse()) == response
    objects = rest["objects"]
    assert objects and all("id" in obj and "relations" in obj and "pick_order" in obj for obj in objects)
    assert all(("security" in obj) == (o.security is not None) for obj, o in zip(objects, result.objects, strict=True))
    for grasp, learned in zip(rest["grasps"], result.grasps.learned_classes, strict=True):
        assert isinstance(grasp["quality_class"], int) and isinstance(grasp["width"], float)
        assert len(grasp["class_probabilities"]) == (LEARNED_CLASSES if learned > 0 else 0)
    if case == "models":
        assert any("security" in obj for obj in objects)
    else:
        assert not any("security" in obj for obj in objects)


def _field_order_paths(data: Any, descriptor: Descriptor, path: str) -> list[str]:
    """Every object in ``data`` whose keys are not in ``descriptor``'s field order."""
    bad: list[str] = []
    if not isinstance(data, dict):
        return bad
    order = [field.name for field in descriptor.fields]
    if list(data) != [name for name in order if name in data]:
        bad.append(path or "<response>")
    for field in descriptor.fields:
        nested = field.message_type
        if field.name not in data or nested is None or nested.GetOptions().map_entry:
            continue
        values = data[field.name] if isinstance(data[field.name], list) else [data[field.name]]
        for i, value in enumerate(values):
            bad += _field_order_paths(value, wire.sub_message(field), f"{path}.{field.name}[{i}]".lstrip("."))
    return bad


@pytest.mark.parametrize("case", ["models", "no_models"])
def test_the_rest_json_keys_follow_the_proto_field_order(plans: dict[str, Any], case: str) -> None:
    """A reader of the JSON finds ``id`` first in every object, zero or not."""
    rest = rest_schema.plan_to_rest(plans[case])
    assert rest["objects"] and rest["grasps"], "the case must have objects and grasps to check"
    assert _field_order_paths(rest, MESSAGES["PlanResponse"], "") == []
