"""Success probability and declines: the calibration file, the decline stage, and both transports.

- ``load_calibration`` reads the knots file and refuses a malformed one with a message
  naming the file and the problem; ``p_success`` is the clamped piecewise-linear map;
- the plan declines an object wider than the gripper opening and, with
  ``decline.min_p_success``, one whose best grasp is unlikely to hold, each with its
  reason and code; no grasp targets a declined object and the pick order leaves out
  the declined and what waits for them;
- end to end, against real ``graspd serve`` processes on loopback (one with a test
  calibration, one with the calibration switched off): the same over REST and gRPC,
  bad options refused naming the field and the limit, and the server plans on after.

The test calibration's knots are made up for these checks (its ``fitted_on`` says
so); the shipped one, ``models/grasp_success/v1``, comes from executed trials.
"""

from __future__ import annotations

import json
import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from loopback import READY_TIMEOUT_S, table_scene

from client.graspd_client import GrpcClient, PlanError, RestClient, pose_from_transform
from client.local_server import LocalServer
from service.core.errors import InvalidArgument
from service.core.grasp import COLUMNS
from service.core.params import DeclineParams, PlanOptions, ScoreParams
from service.core.results import Relation
from service.core.transform import Transform
from service.pipeline.grasp_order import plan_order
from service.pipeline.run import plan
from service.runtime.model_slots import MODEL_SLOTS, LoadedModels, load_models
from service.runtime.onnx_model import ModelLoadError
from service.runtime.success import CALIBRATION_FILE, SuccessCalibration, load_calibration, p_success
from service.scenes import synthetic

# Made-up knots whose p never reaches 0.99 (0.8 at most): enough to check the machinery.
TEST_KNOTS = {
    "analytic": {"score": [0.3, 0.6, 0.9], "p_success": [0.05, 0.5, 0.8]},
    "combined": {"score": [0.3, 0.9], "p_success": [0.1, 0.8]},
}
WIDTH_REASON = re.compile(r"^wider than the gripper opening \((\d+\.\d+) cm narrowest vs 5\.8 cm\)$")
P_REASON = re.compile(r"^best p_success (\d\.\d+) < min_p_success 0\.99$")
BAXTER_OPENING = 0.057666


def calibration_data(**overrides: Any) -> dict[str, Any]:
    data: dict[str, Any] = {
        "name": "grasp_success",
        "version": "test",
        "task": "grasp_success_calibration",
        "scorers": json.loads(json.dumps(TEST_KNOTS)),
        "fitted_on": "made-up knots for the tests, no trials",
    }
    data.update(overrides)
    return data


def write_calibration(directory: Path, data: dict[str, Any]) -> Path:
    directory.mkdir(parents=True, exist_ok=True)
    (directory / CALIBRATION_FILE).write_text(json.dumps(data))
    return directory


# The calibration file ---------------------------------------------------------------
def test_load_calibration_reads_the_knots(tmp_path: Path) -> None:
    directory = write_calibration(tmp_path / "cal", calibration_data(default_min_p_success=0.3))
    calibration = load_calibration(directory / CALIBRATION_FILE)
    assert (calibration.name, calibration.version, calibration.default_min_p_success) == ("grasp_success", "test", 0.3)
    assert calibration.covers("analytic") and calibration.covers("combined") and not calibration.covers("learned")
    assert calibration.maps["analytic"].score == (0.3, 0.6, 0.9)
    assert "no trials" in calibration.fitted_on


def test_p_success_is_the_clamped_piecewise_linear_map(tmp_path: Path) -> None:
    calibration = load_calibration(write_calibration(tmp_path / "cal", calibration_data()) / CALIBRATION_FILE)
    p = p_success(calibration, np.array([0.0, 0.3, 0.45, 0.6, 0.9, 1.0]), "analytic")
    assert p.dtype == np.float32
    np.testing.assert_allclose(p, [0.05, 0.05, 0.275, 0.5, 0.8, 0.8], atol=1e-6)
    with pytest.raises(ValueError, match="no map for scorer 'learned'"):
        p_success(calibration, np.zeros(2), "learned")


MALFORMED: list[tuple[str, Any, str]] = [
    ("not JSON", None, "not a readable JSON file"),
    ("a list", [], "must hold a JSON object"),
    ("no scorers", {"scorers": None}, "has no 'scorers'"),
    ("no fitted_on", {"fitted_on": None}, "has no 'fitted_on'"),
    ("wrong task", {"task": "grasp_quality"}, "declares task 'grasp_quality'"),
    ("unknown scorer", {"scorers": {"best": TEST_KNOTS["analytic"]}}, "unknown scorer(s) ['best']"),
    (
        "knots not increasing",
        {"scorers": {"analytic": {"score": [0.5, 0.5, 0.9], "p_success": [0.1, 0.2, 0.3]}}},
        "scorers.analytic.score must be strictly increasing",
    ),
    (
        "p above 1",
        {"scorers": {"analytic": {"score": [0.1, 0.9], "p_success": [0.1, 1.2]}}},
        "scorers.analytic.p_success must be in [0, 1]",
    ),
    (
        "p decreasing",
        {"scorers": {"analytic": {"score": [0.1, 0.9], "p_success": [0.6, 0.4]}}},
        "scorers.analytic.p_success must be non-decreasing",
    ),
    (
        "lengths differ",
        {"scorers": {"analytic": {"score": [0.1, 0.5, 0.9], "p_success": [0.1, 0.4]}}},
        "scorers.analytic has 3 score knots and 2 p_success values",
    ),
    (
        "one knot",
        {"scorers": {"analytic": {"score": [0.5], "p_success": [0.4]}}},
        "scorers.analytic needs at least 2 knots, has 1",
    ),
    (
        "not numbers",
        {"scorers": {"analytic": {"score": ["low", "high"], "p_success": [0.1, 0.4]}}},
        "scorers.analytic.score must be a list of numbers",
    ),
    ("bad default", {"default_min_p_success": 1.5}, "'default_min_p_success' must be a number in [0, 1]"),
]


@pytest.mark.parametrize("overrides, problem", [case[1:] for case in MALFORMED], ids=[case[0] for case in MALFORMED])
def test_load_calibration_rejects_a_malformed_file_naming_it_and_the_problem(
    tmp_path: Path, overrides: Any, problem: str
) -> None:
    path = tmp_path / CALIBRATION_FILE
    if overrides is None:
        path.write_text("{not json")
    elif isinstance(overrides, list):
        path.write_text("[]")
    else:
        data = calibration_data(**overrides)
        path.write_text(json.dumps({k: v for k, v in data.items() if v is not None}))
    with pytest.raises(ModelLoadError) as error:
        load_calibration(path)
    assert str(error.value).startswith(f"{path}: ") and problem in str(error.value), error.value


def test_the_slot_loads_a_calibration_directory_and_none_switches_it_off(tmp_path: Path) -> None:
    assert MODEL_SLOTS["grasp_success"].default == "grasp_success/v1"
    directory = write_calibration(tmp_path / "cal", calibration_data())
    models = load_models({"grasp_success": str(directory)})
    assert isinstance(models.success_calibration, SuccessCalibration)
    assert models.versions() == {"grasp_success": "grasp_success/test"}
    assert load_models({"grasp_success": "none"}).success_calibration is None
    with pytest.raises(
        ModelLoadError, match=re.escape(f"grasp_success model: {tmp_path / 'missing' / CALIBRATION_FILE}")
    ):
        load_models({"grasp_success": str(tmp_path / "missing")})


# The decline stage in-process --------------------------------------------------------
def wide_and_narrow_scene() -> synthetic.SyntheticScene:
    """A 9 x 9 x 9 cm box (wider than Baxter's 5.8 cm opening every way) beside a 4 x 6 x 8 cm one."""
    cx, cy = synthetic.DEFAULT_CENTER_XY
    sx, sy, thickness = synthetic.DEFAULT_TABLE_SIZE

    def box(object_id: int, name: str, size: tuple[float, float, float], y: float, yaw: float):
        T_world_box = synthetic.pose((cx, cy + y, 0.0), yaw=yaw)
        dims = {"x": size[0], "y": size[1], "z": size[2]}
        return synthetic.SyntheticObject(
            object_id, name, "box", dims, T_world_box, synthetic.make_box(size, T_world_box)
        )

    objects = [box(0, "wide", (0.09, 0.09, 0.09), -0.08, 0.3), box(1, "narrow", (0.04, 0.06, 0.08), 0.08, 0.0)]
    table = synthetic.make_box((sx, sy, thickness), synthetic.pose((cx, cy, -thickness)))
    return synthetic.SyntheticScene("wide_and_narrow", objects, table)


@pytest.fixture(scope="module")
def wide_view() -> tuple[np.ndarray, Transform]:
    """The scene's cloud (every 4th point: the 5 mm voxel grid keeps the same) and its camera pose."""
    rendered = synthetic.render_point_cloud(wide_and_narrow_scene())
    return rendered.points_world[::4].copy(), Transform.from_matrix(rendered.T_world_camera)


@pytest.fixture(scope="module")
def test_models(tmp_path_factory: pytest.TempPathFactory) -> LoadedModels:
    directory = write_calibration(tmp_path_factory.mktemp("calibration"), calibration_data())
    return load_models({"grasp_success": str(directory), "relation": "relation_mlp/v1"})


def test_the_wide_object_is_declined_and_check_width_false_keeps_it(wide_view, test_models) -> None:
    points, camera = wide_view
    result = plan(points, PlanOptions(camera_pose=camera), models=test_models)
    wide = [o for o in result.objects if o.decline_code == "WIDER_THAN_OPENING"]
    assert len(result.objects) == 2 and len(wide) == 1 and result.counts["declined"] == 1
    match = WIDTH_REASON.match(wide[0].declined)
    assert match and float(match.group(1)) > 100 * BAXTER_OPENING, wide[0].declined
    assert wide[0].id not in result.grasps.object_ids and wide[0].id not in result.pick_order
    assert wide[0].pick_order == -1
    other = next(o for o in result.objects if o is not wide[0])
    assert other.decline_code == "NOT_DECLINED" and other.declined == "" and other.id in result.grasps.object_ids

    kept = plan(points, PlanOptions(camera_pose=camera, decline=DeclineParams(check_width=False)), models=test_models)
    assert all(o.decline_code != "WIDER_THAN_OPENING" for o in kept.objects) and kept.counts["declined"] == 0


def test_the_calibrations_default_min_p_success_applies_when_the_request_sets_none(tmp_path: Path) -> None:
    directory = write_calibration(tmp_path / "cal", calibration_data(default_min_p_success=0.99))
    models = load_models({"grasp_success": str(directory)})
    declined = plan(table_scene(), models=models)
    assert declined.objects and all(o.decline_code == "BELOW_MIN_P_SUCCESS" for o in declined.objects)
    assert len(declined.grasps) == 0 and declined.counts["declined"] == len(declined.objects)
    assert all(P_REASON.match(o.declined) for o in declined.objects), [o.declined for o in declined.objects]
    off = plan(table_scene(), PlanOptions(decline=DeclineParams(min_p_success=0.0)), models=models)
    assert len(off.grasps) > 0 and off.counts["declined"] == 0


def test_grasps_are_ranked_by_p_success_and_the_grasps_are_those_of_the_score_ranking(test_models) -> None:
    calibrated = plan(table_scene(), models=test_models)
    uncalibrated = plan(table_scene(), models=LoadedModels(relation=test_models.relation))
    p = calibrated.grasps.p_success
    assert len(p) > 0 and (p >= 0).all() and (p <= 1).all() and (np.diff(p) <= 0).all()
    assert calibrated.versions["grasp_success"] == "grasp_success/test"
    # a monotone map ranks as the score did: the same grasps in the same order, p_success added
    before = COLUMNS["p_success"][0]  # every column but p_success
    np.testing.assert_array_equal(calibrated.grasps.array[:, :before], uncalibrated.grasps.array[:, :before])
    assert (uncalibrated.grasps.p_success == 0).all() and "grasp_success" not in uncalibrated.versions


def test_a_scorer_the_calibration_does_not_map_gets_no_p_success(tmp_path: Path) -> None:
    models = load_models(
        {
            "grasp_success": str(write_calibration(tmp_path / "cal", calibration_data())),
            "grasp_quality": "pointnet_grasp/v1",
        }
    )
    options = PlanOptions(score=ScoreParams(scorer="learned"), decline=DeclineParams(min_p_success=0.5))
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), options, models=models)
    assert error.value.field == "decline.min_p_success" and "no map for scorer 'learned'" in error.value.message
    result = plan(table_scene(), PlanOptions(score=ScoreParams(scorer="learned")), models=models)
    assert (result.grasps.p_success == 0).all() and "grasp_success" not in result.versions


def test_min_p_success_without_a_calibration_is_the_requests_error() -> None:
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(decline=DeclineParams(min_p_success=0.3)))
    assert error.value.field == "decline.min_p_success"
    assert "no success calibration is loaded" in error.value.message
    assert len(plan(table_scene(), PlanOptions(decline=DeclineParams(min_p_success=0.0))).grasps) > 0


def _relation(other: int, kind: Any) -> Relation:
    return Relation(other_id=other, kind=kind, probability=0.9)


def test_the_pick_order_leaves_out_declined_objects_and_what_waits_for_them() -> None:
    # 1 rests on 0, 2 rests on 1 (a tower), 3 stands apart
    relations = {
        0: [_relation(1, "supports")],
        1: [_relation(0, "supported_by"), _relation(2, "supports")],
        2: [_relation(1, "supported_by")],
    }
    ids, extents = [0, 1, 2, 3], dict.fromkeys(range(4), 0.04)
    shapes: dict[int, str] = {}
    assert plan_order(ids, relations, shapes, extents).order == (3, 2, 1, 0)
    top_declined = plan_order(ids, relations, shapes, extents, declined=[2])
    assert top_declined.order == (3,) and top_declined.left_out == {0, 1, 2}  # nothing under it may go
    bottom_declined = plan_order(ids, relations, shapes, extents, declined=[0])
    assert bottom_declined.order == (3, 2, 1) and bottom_declined.left_out == {0}
    assert bottom_declined.sets == plan_order(ids, relations, shapes, extents).sets  # still related, still scored


# Both transports against real servers ------------------------------------------------
def _serve(log: Path, calibration: str) -> LocalServer:
    # No executed-success model: these servers' default scorer is the analytic one, whose
    # p_success comes from the calibration under test.
    args = ["--success-calibration", calibration, "--success-model", "none", "--grasp-quality-model", "none"]
    return LocalServer(
        log,
        extra_args=[*args, "--log-level", "warning"],
        ready_timeout_s=READY_TIMEOUT_S,
    )


@pytest.fixture(scope="module")
def calibrated_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    directory = write_calibration(tmp_path_factory.mktemp("served_calibration"), calibration_data())
    with _serve(tmp_path_factory.mktemp("calibrated") / "serve.log", str(directory)) as server:
        yield server


@pytest.fixture(scope="module")
def uncalibrated_server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    with _serve(tmp_path_factory.mktemp("uncalibrated") / "serve.log", "none") as server:
        yield server


def both(server: LocalServer, points: np.ndarray, options: dict[str, Any] | None = None, **cloud: Any):
    """The same request over REST and gRPC: [rest response, grpc response]."""
    with RestClient(server.http_url, timeout=60.0) as rest, GrpcClient(server.grpc_target, timeout=60.0) as grpc_:
        return [client.plan(points, options, **cloud) for client in (rest, grpc_)]


def both_refuse(server: LocalServer, points: np.ndarray, options: dict[str, Any]) -> list[PlanError]:
    errors = []
    with RestClient(server.http_url, timeout=60.0) as rest, GrpcClient(server.grpc_target, timeout=60.0) as grpc_:
        for client in (rest, grpc_):
            with pytest.raises(PlanError) as error:
                client.plan(points, options)
            errors.append(error.value)
    assert errors[0].http_status == 400 and errors[0].code == "INVALID_ARGUMENT", errors[0]
    assert errors[1].code == "INVALID_ARGUMENT", errors[1]
    return errors


def _grasped(response: dict[str, Any]) -> set[int]:
    return {g["object_id"] for g in response["grasps"]}


def declined_count(server: LocalServer, code: str) -> float:
    text = httpx.get(f"{server.http_url}/metrics", timeout=10).text
    found = re.search(rf'^graspd_objects_declined_total{{code="{code}"}} (\S+)$', text, re.M)
    return float(found.group(1)) if found else 0.0


def test_a_wide_object_is_declined_on_both_transports_and_the_server_serves_on(calibrated_server, wide_view) -> None:
    points, camera = wide_view
    declined_before = declined_count(calibrated_server, "WIDER_THAN_OPENING")
    for response in both(calibrated_server, points, camera_pose=pose_from_transform(camera)):
        codes = {o["id"]: o["decline_code"] for o in response["objects"]}
        wide = [o for o in response["objects"] if o["decline_code"] == "WIDER_THAN_OPENING"]
        assert len(wide) == 1 and len(codes) == 2, codes
        assert WIDTH_REASON.match(wide[0]["declined"]), wide[0]["declined"]
        assert wide[0]["id"] not in _grasped(response) and wide[0]["id"] not in response["pick_order"]
        others = [o for o in response["objects"] if o is not wide[0]]
        assert others[0]["declined"] == "" and others[0]["decline_code"] == "NOT_DECLINED"
        assert _grasped(response) == {others[0]["id"]}
        assert response["counts"]["declined"] == 1
    assert declined_count(calibrated_server, "WIDER_THAN_OPENING") == declined_before + 2  # one per transport
    # still serving: an ordinary plan, and both health checks
    assert all(len(r["grasps"]) > 0 for r in both(calibrated_server, table_scene()))
    with GrpcClient(calibrated_server.grpc_target) as client:
        assert client.health("") == "SERVING"
    with RestClient(calibrated_server.http_url) as client:
        assert client.ready()


def test_an_unreachable_min_p_success_declines_every_object_on_both_transports(calibrated_server) -> None:
    for response in both(calibrated_server, table_scene(), {"decline": {"min_p_success": 0.99}}):
        assert response["objects"] and response["grasps"] == [], response["grasps"][:1]
        for obj in response["objects"]:
            assert obj["decline_code"] == "BELOW_MIN_P_SUCCESS" and P_REASON.match(obj["declined"]), obj["declined"]
        assert response["counts"]["declined"] == len(response["objects"])
        assert response["pick_order"] == []


def test_p_success_is_on_every_grasp_in_range_and_ranks_them_on_both_transports(calibrated_server) -> None:
    rest, grpc_ = both(calibrated_server, table_scene())
    for response in (rest, grpc_):
        p = [g["p_success"] for g in response["grasps"]]
        assert p and all(isinstance(v, float) and 0.0 <= v <= 1.0 for v in p), p
        assert all(a >= b for a, b in zip(p, p[1:])), p
        assert response["versions"]["grasp_success"] == "grasp_success/test"
    assert [g["p_success"] for g in rest["grasps"]] == [g["p_success"] for g in grpc_["grasps"]]


@pytest.mark.parametrize("value", [1.5, -0.1])
def test_a_min_p_success_out_of_range_is_refused_naming_the_field_and_the_limit(calibrated_server, value) -> None:
    for error in both_refuse(calibrated_server, table_scene(), {"decline": {"min_p_success": value}}):
        assert error.field == "options.decline.min_p_success", error
        assert f"must be in [0.0, 1.0], got {value}" in error.message, error.message


def test_a_min_p_success_that_is_not_a_number_is_refused_naming_the_field_and_the_limit(calibrated_server) -> None:
    # gRPC cannot carry a string in a double field; REST gets the JSON as sent
    with RestClient(calibrated_server.http_url) as client, pytest.raises(PlanError) as error:
        client.plan(table_scene(), {"decline": {"min_p_success": "high"}})
    assert error.value.http_status == 400 and error.value.field == "options.decline.min_p_success"
    assert "must be a number in [0.0, 1.0], got 'high'" in error.value.message, error.value.message


def test_min_p_success_with_the_calibration_switched_off_is_refused_clearly(uncalibrated_server) -> None:
    for error in both_refuse(uncalibrated_server, table_scene(), {"decline": {"min_p_success": 0.3}}):
        assert error.field == "options.decline.min_p_success", error
        assert "no success calibration is loaded" in error.message, error.message
    for response in both(uncalibrated_server, table_scene(), {"decline": {"min_p_success": 0}}):
        assert response["grasps"] and all(g["p_success"] == 0 for g in response["grasps"])
        assert "grasp_success" not in response["versions"] and response["counts"]["declined"] == 0
