"""A chosen target, and warnings about suspicious input (``service.pipeline.targets``,
``service.pipeline.input_checks``).

- in-process: a target by object id or by a point gives grasps on that object only, the
  very grasps a full plan gives it, with every object still described; a target that
  selects nothing is ``InvalidArgument`` naming the target field and saying what is there;
- each warning fires on the input it is for (a cloud in millimetres, a camera 10 m away
  or below the table, a workspace box that holds almost nothing, a cloud with no table,
  an object too small for the segments' size filter) and a clean scene has none;
- end to end, against the session's real ``graspd serve`` on loopback: the same over
  REST and gRPC, errors with the field, and the server plans on after.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from loopback import _box_surface, table_scene

from client.graspd_client import PlanError
from service.core.errors import InvalidArgument
from service.core.params import FilterParams, PlanOptions, SegmentParams, Target, Workspace
from service.core.transform import Transform
from service.pipeline.run import plan


def _codes(result: Any) -> list[str]:
    return [w.code for w in result.warnings]


@pytest.fixture(scope="module")
def full_plan() -> Any:
    return plan(table_scene(), PlanOptions())


def test_a_target_by_object_id_gets_the_grasps_a_full_plan_gives_that_object(full_plan) -> None:
    ids = sorted(set(full_plan.grasps.object_ids.tolist()))
    assert len(ids) == 2, ids  # both boxes have grasps, so each target is a real choice
    for object_id in ids:
        targeted = plan(table_scene(), PlanOptions(target=Target(object_id=object_id)))
        assert targeted.target_object_id == object_id
        assert set(targeted.grasps.object_ids.tolist()) == {object_id}
        mine = full_plan.grasps[full_plan.grasps.object_ids == object_id]
        np.testing.assert_array_equal(targeted.grasps.positions, mine.positions)
        np.testing.assert_array_equal(targeted.grasps.rotation_matrices, mine.rotation_matrices)
        assert [o.id for o in targeted.objects] == [o.id for o in full_plan.objects]  # all still there
    assert full_plan.target_object_id is None


def test_a_target_by_point_selects_the_object_under_it(full_plan) -> None:
    for obj in full_plan.objects:
        top = obj.centroid + np.array([0.0, 0.0, obj.top_height - obj.centroid[2]])  # on its top face
        targeted = plan(table_scene(), PlanOptions(target=Target(point=tuple(top))))
        assert targeted.target_object_id == obj.id
        assert set(targeted.grasps.object_ids.tolist()) <= {obj.id}


def test_a_target_that_selects_nothing_says_what_is_there() -> None:
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(target=Target(point=(0.5, 0.5, 0.3))))
    assert error.value.field == "target.point"
    assert error.value.message.startswith("no object within 0.02 m of [0.5, 0.5, 0.3] (objects [0, 1]; the nearest")
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(target=Target(object_id=7)))
    assert error.value.field == "target.object_id"
    assert error.value.message.startswith("no object 7 in this plan (objects [0, 1])")
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(target=Target()))
    assert error.value.field == "target"
    assert error.value.message == "give exactly one of point, object_id, pixel and mask"


def test_a_clean_scene_has_no_warnings(full_plan) -> None:
    assert full_plan.warnings == ()


def test_a_cloud_in_millimetres_is_flagged() -> None:
    result = plan(table_scene() * 1000.0, PlanOptions(camera_pose=Transform(translation=(0.0, -400.0, 600.0))))
    assert _codes(result)[:2] == ["CLOUD_SPAN_OVER_20M", "MEDIAN_DEPTH_OVER_5M"]
    message = result.warnings[0].message
    assert "spans 590.0 m" in message and "millimetres" in message  # the 0.59 m table grid


def test_a_camera_far_away_or_below_the_table_is_flagged() -> None:
    far = plan(table_scene(), PlanOptions(camera_pose=Transform(translation=(0.0, 0.0, 10.0))))
    assert _codes(far) == ["MEDIAN_DEPTH_OVER_5M"]
    below = plan(table_scene(), PlanOptions(camera_pose=Transform(translation=(0.0, -0.3, -0.5))))
    assert _codes(below) == ["CAMERA_BELOW_TABLE"]
    assert "0.500 m below the support plane" in below.warnings[0].message


def test_a_workspace_that_holds_almost_nothing_is_flagged() -> None:
    wall = np.random.default_rng(0).uniform([-5, 3, 0], [5, 3.2, 5], (60000, 3))  # a far wall, cropped out
    points = np.vstack([table_scene(), wall])
    result = plan(points, PlanOptions(filter=FilterParams(workspace=Workspace((-0.3, -0.3, -0.05), (0.3, 0.3, 0.3)))))
    assert "FEW_POINTS_IN_WORKSPACE" not in _codes(result)  # 9% of the points: fine
    tight = Workspace((0.03, -0.02, -0.05), (0.07, 0.02, 0.3))
    result = plan(points, PlanOptions(filter=FilterParams(workspace=tight)))
    assert _codes(result)[0] == "FEW_POINTS_IN_WORKSPACE", _codes(result)


def _small_cube_scene() -> np.ndarray:
    """The loopback table with one 1.2 cm cube on it: a dozen points above the table after
    the voxel grid, fewer than a segment needs by default."""
    grid = np.mgrid[-0.3:0.3:0.01, -0.3:0.3:0.01].reshape(2, -1).T
    table = np.column_stack([grid, np.zeros(len(grid))])
    return np.concatenate([table, _box_surface((0.05, 0.0, 0.0), (0.012, 0.012, 0.012))]).astype("<f4")


def test_points_above_the_table_in_no_object_are_flagged_with_the_limit() -> None:
    result = plan(_small_cube_scene(), PlanOptions())
    assert not result.objects and _codes(result) == ["ONLY_SMALL_SEGMENTS"]
    assert "options.segmentation.min_points (30)" in result.warnings[0].message
    # what the sentence says to do: a lower min_points finds the cube and plans on it
    lowered = plan(_small_cube_scene(), PlanOptions(segment=SegmentParams(min_points=5)))
    assert len(lowered.objects) == 1 and len(lowered.grasps) > 0 and lowered.warnings == ()


def test_a_cloud_with_no_table_is_flagged() -> None:
    blob = np.random.default_rng(1).normal(0.0, 0.05, (4000, 3))
    result = plan(blob, PlanOptions())
    assert "NO_SUPPORT_PLANE" in _codes(result)


# End to end ---------------------------------------------------------------------------------
def test_targets_and_warnings_on_both_transports(rest_client, grpc_client) -> None:
    full = rest_client.plan(table_scene())
    object_id = full["grasps"][0]["object_id"]
    expected = [g["position"] for g in full["grasps"] if g["object_id"] == object_id]
    for client in (rest_client, grpc_client):
        targeted = client.plan(table_scene(), target={"object_id": object_id})
        assert targeted["target_object_id"] == object_id
        assert [g["position"] for g in targeted["grasps"]] == expected
        assert targeted["warnings"] == []
        # a camera below the table, with its sentence
        warned = client.plan(table_scene(), camera_pose={"position": [0.0, -0.3, -0.5]})
        assert [w["code"] for w in warned["warnings"]] == ["CAMERA_BELOW_TABLE"]
        assert "below the support plane" in warned["warnings"][0]["message"]
        assert "target_object_id" not in warned
        # a cube too small for the size filter: the warning names the limit, and the limit lowered plans it
        small = client.plan(_small_cube_scene())
        assert [w["code"] for w in small["warnings"]] == ["ONLY_SMALL_SEGMENTS"] and not small["objects"]
        assert "options.segmentation.min_points (30)" in small["warnings"][0]["message"]
        lowered = client.plan(_small_cube_scene(), {"segmentation": {"min_points": 5}})
        # (found; whether it gets a grasp is the served scorer's to say: it may decline so small a cube)
        assert len(lowered["objects"]) == 1 and lowered["warnings"] == []
        for target, field in (({"object_id": 7}, "target.object_id"), ({"point": [0.5, 0.5, 0.3]}, "target.point")):
            with pytest.raises(PlanError) as error:
                client.plan(table_scene(), target=target)
            assert error.value.code == "INVALID_ARGUMENT" and f"{field}: no object" in str(error.value), error.value
        assert client.plan(table_scene())["grasps"]  # serving on
