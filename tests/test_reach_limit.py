"""The sampler's reach limit: an approach cone about any axis of the cloud's frame and a
reachable box for the grasp position (``SampleParams``, ``service.pipeline.sampling.ReachLimit``).

- in-process: a cone about a tilted axis, given in a cloud frame that is itself tilted
  against the table, holds for every grasp (checked in that frame), and the default
  cone gives grasps outside it, so the check can fail; the box keeps every grasp
  inside and names the object it leaves without one ``OUT_OF_REACH``; a cone nothing
  can reach does the same for every object; no approach ever comes from under the table;
- end to end, against the session's real ``graspd serve`` on loopback: the same limit
  over REST and gRPC gives the same grasps inside it, bad values are refused naming
  the field and the limit, and the server plans on after.
"""

from __future__ import annotations

from typing import Any

import numpy as np
import pytest
from loopback import table_scene
from scipy.spatial.transform import Rotation

from client.graspd_client import PlanError
from service.core.params import PlanOptions, SampleParams, Workspace
from service.core.transform import Transform
from service.pipeline.run import plan, sample_scene, segment_scene
from service.pipeline.sampling import ReachLimit

# The cloud's frame tilted against the table: a camera-like frame, so the axis a request
# names has to be carried into the table frame and back.
R_CLOUD_TABLE = Rotation.from_euler("xz", [30.0, 40.0], degrees=True)
TILTED_AXIS_TABLE = np.array([0.0, 0.6, -0.8])  # 36.9 deg from straight down, towards +y
CONE_DEG = 25.0
# Around the 5 cm cube of ``table_scene`` (centre (-0.12, 0.1)); the 4 x 6 cm box at (0.05, 0) is
# outside. (The box's one closing that fits is along x, so the cone's axis tilts towards y:
# about x it would leave that closing no approach within 25 degrees.)
BOX_LOWER, BOX_UPPER = (-0.2, 0.0, -0.05), (-0.05, 0.2, 0.3)
BOX = {"lower": list(BOX_LOWER), "upper": list(BOX_UPPER)}


def _angles_deg(directions: np.ndarray, axis: np.ndarray) -> np.ndarray:
    cos = directions @ (axis / np.linalg.norm(axis))
    return np.degrees(np.arccos(np.clip(cos, -1.0, 1.0)))


def _approaches(grasps: Any) -> np.ndarray:
    return grasps.approaches


def _tilted_cloud() -> np.ndarray:
    return R_CLOUD_TABLE.apply(table_scene().astype(float))


def test_a_tilted_cone_in_a_tilted_cloud_frame_holds_for_every_grasp() -> None:
    points = _tilted_cloud()
    axis_cloud = R_CLOUD_TABLE.apply(TILTED_AXIS_TABLE)
    up_cloud = R_CLOUD_TABLE.apply([0.0, 0.0, 1.0])
    free = plan(points, PlanOptions(frame="camera_tilted"))
    assert (_angles_deg(_approaches(free.grasps), axis_cloud) > CONE_DEG + 1.0).any()  # the default leaves the cone

    limited = plan(
        points,
        PlanOptions(
            frame="camera_tilted",
            sample=SampleParams(approach_axis=tuple(axis_cloud), max_approach_angle_deg=CONE_DEG),
        ),
    )
    approaches = _approaches(limited.grasps)
    assert len(approaches) > 0
    assert (_angles_deg(approaches, axis_cloud) <= CONE_DEG + 1e-6).all()
    assert (approaches @ up_cloud <= 1e-9).all()  # never from under the table
    # the sweep starts at the axis: tilted grasps found, none of them straight down
    assert (_angles_deg(approaches, -up_cloud) > 5.0).all()


def test_a_cone_that_holds_straight_down_only_drops_the_candidates_outside_it() -> None:
    # a robot that reaches down and towards +x (the simulated Baxter's shape of limit)
    wide = SampleParams(approach_axis=(0.5, 0.0, -0.8660254), max_approach_angle_deg=45.0)
    found = {}
    for name, sample in (("free", SampleParams()), ("limited", wide)):
        options = PlanOptions(sample=sample)
        rng = np.random.default_rng(options.seed)
        scene = segment_scene(table_scene(), options, rng=rng)
        found[name] = (sample_scene(scene, options, rng).candidates, scene.T_table_cloud)
    (free, T_table_cloud), (limited, _) = found["free"], found["limited"]
    axis_table = T_table_cloud.rotation.apply(np.array(wide.approach_axis))
    inside = _angles_deg(free.approaches, axis_table) <= 45.0 + 1e-6
    assert 0 < inside.sum() < len(free)  # the cone drops some and keeps others
    np.testing.assert_array_equal(limited.array, free[inside].array)


def test_the_reachable_box_keeps_grasps_inside_and_names_the_object_outside_out_of_reach() -> None:
    options = PlanOptions(sample=SampleParams(reachable_box=Workspace(BOX_LOWER, BOX_UPPER)))
    result = plan(table_scene(), options)
    positions = result.grasps.positions
    assert len(positions) > 0
    assert ((positions >= BOX["lower"]) & (positions <= BOX["upper"])).all()
    by_code = {o.decline_code: o for o in result.objects}
    assert set(by_code) == {"NOT_DECLINED", "OUT_OF_REACH"}, by_code
    outside = by_code["OUT_OF_REACH"]
    assert outside.centroid[0] > BOX["upper"][0]  # the box at x = 0.05
    assert outside.declined.startswith("out of reach: all ") and outside.declined.endswith("outside the reachable box")
    assert outside.id not in set(result.grasps.object_ids.tolist())
    assert result.counts["declined"] == 0  # not a decline: the robot could move, the grasps exist
    unlimited = plan(table_scene(), PlanOptions())
    assert outside.id in set(unlimited.grasps.object_ids.tolist())


def test_a_cone_nothing_can_reach_leaves_every_object_out_of_reach() -> None:
    # 80 degrees about straight up: every approach would come from under the table
    result = plan(table_scene(), PlanOptions(sample=SampleParams(approach_axis=(0, 0, 1), max_approach_angle_deg=80)))
    assert len(result.grasps) == 0 and result.objects
    for obj in result.objects:
        assert obj.decline_code == "OUT_OF_REACH", obj
        assert (
            "grasp frames outside the approach cone (80 deg about (0.00, 0.00, 1.00) in the cloud frame)"
            in obj.declined
        ), obj.declined


@pytest.mark.parametrize("angle", [0.0, 45.0, 90.0, 120.0, 180.0])
def test_no_approach_from_under_the_table_whatever_the_cone(angle: float) -> None:
    rotations = Rotation.random(2000, random_state=3).as_matrix()
    ok = ReachLimit(max_angle_deg=angle).approach_ok(rotations)
    approach = rotations[:, :, 0]
    assert (approach[ok, 2] <= 1e-9).all()
    expected = (_angles_deg(approach, np.array([0.0, 0.0, -1.0])) <= angle + 1e-6) & (approach[:, 2] <= 1e-9)
    np.testing.assert_array_equal(ok, expected)


def test_the_limit_is_carried_from_the_cloud_frame_into_the_table_frame() -> None:
    axis_cloud = R_CLOUD_TABLE.apply(TILTED_AXIS_TABLE) * 3.0  # any length
    T_table_cloud = plan_transform()
    limit = ReachLimit.from_params(SampleParams(approach_axis=tuple(axis_cloud)), T_table_cloud)
    np.testing.assert_allclose(limit.axis, TILTED_AXIS_TABLE, atol=1e-12)
    box = Workspace((0.0, 0.0, 0.0), (0.1, 0.1, 0.1))
    limit = ReachLimit.from_params(SampleParams(reachable_box=box), T_table_cloud)
    inside_cloud, outside_cloud = np.array([[0.05, 0.05, 0.05]]), np.array([[0.05, 0.05, 0.15]])
    assert limit.position_ok(T_table_cloud.apply(inside_cloud)).all()
    assert not limit.position_ok(T_table_cloud.apply(outside_cloud)).any()


def plan_transform() -> Transform:
    """T_table_cloud of the tilted cloud."""
    return Transform(R_CLOUD_TABLE.inv())


# End to end ---------------------------------------------------------------------------------
LIMIT = {"approach_axis": TILTED_AXIS_TABLE.tolist(), "max_approach_angle_deg": CONE_DEG, "reachable_box": BOX}


def test_the_reach_limit_on_both_transports_gives_the_same_grasps_inside_it(rest_client, grpc_client) -> None:
    responses = [c.plan(table_scene(), {"sampling": LIMIT, "seed": 5}) for c in (rest_client, grpc_client)]
    poses = []
    for response in responses:
        assert response["grasps"], response["objects"]
        approaches = np.array([[g["approach"][k] for k in "xyz"] for g in response["grasps"]])
        positions = np.array([[g["position"][k] for k in "xyz"] for g in response["grasps"]])
        assert (_angles_deg(approaches, TILTED_AXIS_TABLE) <= CONE_DEG + 1e-6).all()
        assert ((positions >= BOX["lower"]) & (positions <= BOX["upper"])).all()
        codes = sorted(o["decline_code"] for o in response["objects"])
        assert codes == ["NOT_DECLINED", "OUT_OF_REACH"], codes
        poses.append(np.hstack([positions, approaches]))
    np.testing.assert_allclose(poses[0], poses[1], atol=1e-6)


BAD_LIMITS = [
    ({"approach_axis": [0, 0, 0]}, "options.sampling.approach_axis", "must be 3 finite numbers, not all zero"),
    ({"max_approach_angle_deg": 200}, "options.sampling.max_approach_angle_deg", "must be in [0.0, 180.0]"),
    (
        {"reachable_box": {"lower": [0, 0, 0], "upper": [1, -1, 1]}},
        "options.sampling.reachable_box",
        "lower [0.0, 0.0, 0.0] must be < upper [1.0, -1.0, 1.0] on every axis",
    ),
    ({"reachable_box": {"upper": [1, 1, 1]}}, "options.sampling.reachable_box.lower", "required"),
]


@pytest.mark.parametrize("sampling, field, message", BAD_LIMITS, ids=[case[1] for case in BAD_LIMITS])
def test_a_bad_reach_limit_is_refused_naming_the_field_and_the_server_plans_on(
    rest_client, grpc_client, sampling: dict[str, Any], field: str, message: str
) -> None:
    for client in (rest_client, grpc_client):
        with pytest.raises(PlanError) as error:
            client.plan(table_scene(), {"sampling": sampling})
        assert error.value.code == "INVALID_ARGUMENT", error.value
        assert field in str(error.value) and message in str(error.value), str(error.value)
        assert client.plan(table_scene())["grasps"]
