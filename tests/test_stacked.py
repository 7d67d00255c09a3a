"""The classify / relate / order stages end to end: a simulated box on a box (PyBullet
DIRECT, the D415's view) through the real server on loopback, both transports, with
the shipped relation network; and the same plan in-process without it."""

from __future__ import annotations

import argparse
import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

# The sim extra is part of `make test`: without PyBullet these fail, as tests/test_sim.py does.
from client.graspd_client import pose_from_transform
from client.sim import stack_tops
from client.sim.assets import ObjectSpec
from client.sim.benchmark import objects_in_round, parse_objects_per_scene
from client.sim.planners import PlannedGrasp, choose_grasp, first_point_per_voxel, holding_up
from client.sim.relations_truth import body_tilt, scene_relations
from client.sim.simulation import BaxterCell, CellConfig
from service.core.params import PlanOptions, SampleParams
from service.core.transform import Transform
from service.pipeline.run import plan
from service.runtime.model_slots import LoadedModels

SHAPE_CLASSES = ("cube", "cylinder", "pyramid", "other")


@pytest.fixture(scope="module")
def stacked_view():
    """(points (N, 3) float32 base frame, T_world_camera, {"base", "top", "cylinder"} -> true centre xyz):
    a 6 x 8 x 6 cm box, a 3 x 3.5 x 4 cm box resting on it turned by 0.5 rad, a cylinder
    13 cm away; cropped to 36 x 36 cm around them and thinned to a 3 mm grid (as the
    benchmark's planner thins). (The top box turned on the base keeps the convexity
    segmentation from merging the two at the crease; aligned and flush, it may.)"""
    with BaxterCell(CellConfig(), ()) as cell:
        c, table = cell.config.center, cell.config.table_top_z
        base = cell.spawn(
            ObjectSpec("t/base", "box", dims=(0.06, 0.08, 0.06)),
            [c[0], c[1], 0.2],
            Rotation.from_euler("z", 0.2).as_quat(),
            bottom_z=table + 0.001,
        )
        top = cell.spawn(
            ObjectSpec("t/top", "box", dims=(0.03, 0.035, 0.04)),
            [c[0], c[1], 0.3],
            Rotation.from_euler("z", 0.7).as_quat(),
            bottom_z=cell.p.getAABB(base)[1][2] + 0.002,
        )
        cylinder = cell.spawn(
            ObjectSpec("t/cylinder", "cylinder", dims=(0.02, 0.06)),
            [c[0] + 0.02, c[1] + 0.13, 0.2],
            [0, 0, 0, 1],
            bottom_z=table + 0.001,
        )
        cell.settle()
        truth = {
            name: np.asarray(cell.p.getBasePositionAndOrientation(body)[0])
            for name, body in (("base", base), ("top", top), ("cylinder", cylinder))
        }
        observation = cell.observe(np.random.default_rng(0))
    points = observation.points
    keep = (
        (np.abs(points[:, 0] - c[0]) < 0.18)
        & (np.abs(points[:, 1] - c[1] - 0.05) < 0.18)
        & (points[:, 2] > table - 0.02)
    )
    return first_point_per_voxel(points[keep], 0.003).astype(np.float32), observation.T_world_camera, truth


def _by_role(response: dict, truth: dict) -> dict[str, dict]:
    """Each true object -> the response object whose centroid is nearest its centre."""
    objects = response["objects"]

    def centroid(o):
        return np.array([o["centroid"][k] for k in "xyz"])

    return {name: min(objects, key=lambda o: np.linalg.norm(centroid(o) - centre)) for name, centre in truth.items()}


@pytest.mark.parametrize("transport", ["rest", "grpc"])
def test_plan_orders_a_box_on_a_box(transport, stacked_view, rest_client, grpc_client):
    points, T_world_camera, truth = stacked_view
    client = rest_client if transport == "rest" else grpc_client
    # The 6 cm base is wider than the 5.8 cm opening, so by default it is declined and left out of the
    # order (tests/test_decline.py); the order of all three is what this test is about.
    options = {"seed": 0, "decline": {"check_width": False, "min_p_success": 0}}
    response = client.plan(points, options, frame="base", camera_pose=pose_from_transform(T_world_camera))
    assert "relation" in response["versions"], response["versions"]  # the shipped relation_mlp is loaded
    assert len(response["objects"]) == 3
    role = _by_role(response, truth)
    base, top, cylinder = role["base"], role["top"], role["cylinder"]
    assert len({base["id"], top["id"], cylinder["id"]}) == 3

    # relations, from each object's view
    assert {(r["other_id"], r["kind"]) for r in base["relations"]} == {(top["id"], "supports")}
    assert {(r["other_id"], r["kind"]) for r in top["relations"]} == {(base["id"], "supported_by")}
    assert cylinder["relations"] == []
    assert all(0.5 <= r["probability"] <= 1.0 for r in base["relations"] + top["relations"])

    # sets and security scores (psi discrete 3 / top 2 / bottom 1, + class + size)
    assert (cylinder["order_set"], top["order_set"], base["order_set"]) == ("discrete", "top", "bottom")
    assert (cylinder["security"]["relation"], top["security"]["relation"], base["security"]["relation"]) == (
        3.0,
        2.0,
        1.0,
    )
    for o in (base, top, cylinder):
        s = o["security"]
        assert s["total"] == pytest.approx(s["relation"] + s["shape"] + s["size"])
        assert o["size_class"] in ("small", "medium", "large")
        if "shape_classifier" in response["versions"]:
            assert o["shape_class"] in SHAPE_CLASSES and 0.0 < o["shape_confidence"] <= 1.0
        else:
            assert o["shape_class"] == "unknown" and s["shape"] == pytest.approx(0.2)

    # the order: discrete first, the top before the box it rests on
    assert [int(i) for i in response["pick_order"]] == [cylinder["id"], top["id"], base["id"]]
    assert (cylinder["pick_order"], top["pick_order"], base["pick_order"]) == (0, 1, 2)
    pick_of = {o["id"]: o["pick_order"] for o in response["objects"]}
    assert response["grasps"] and all(g["pick"] == pick_of[g["object_id"]] for g in response["grasps"])
    assert {"classify", "relate", "order"} <= set(response["timings_ms"])


def test_without_the_relation_model_nothing_is_ordered(stacked_view):
    points, T_world_camera, _ = stacked_view
    result = plan(points.astype(np.float64), PlanOptions(camera_pose=T_world_camera), models=LoadedModels())
    assert len(result.objects) == 3
    assert result.pick_order == ()
    assert all(
        o.security is None and o.pick_order == -1 and o.relations == () and o.shape_class == "unknown"
        for o in result.objects
    )
    assert all(o.size_class in ("small", "medium", "large") for o in result.objects)


def test_simulator_relation_labels():
    """client.sim.relations_truth on a settled scene: a box on a box, a long box leaning
    on the base's side, a cylinder apart."""
    with BaxterCell(CellConfig(), ()) as cell:
        c, table = cell.config.center, cell.config.table_top_z
        base = cell.spawn(
            ObjectSpec("t/base", "box", dims=(0.045, 0.07, 0.08)),
            [c[0], c[1], 0.2],
            [0, 0, 0, 1],
            bottom_z=table + 0.001,
        )
        top = cell.spawn(
            ObjectSpec("t/top", "box", dims=(0.035, 0.04, 0.03)),
            [c[0], c[1], 0.3],
            [0, 0, 0, 1],
            bottom_z=cell.p.getAABB(base)[1][2] + 0.002,
        )
        length, tilt = 0.09, 0.45  # as BaxterCell._stacked places its leaning box
        face = cell.p.getAABB(base)[1][0]
        centre_x = face + 0.015 / np.cos(tilt) + length / 2 * np.sin(tilt) + 0.004
        lean = cell.spawn(
            ObjectSpec("t/lean", "box", dims=(0.03, 0.035, length)),
            [centre_x, c[1], 0.3],
            Rotation.from_euler("y", -tilt).as_quat(),
            bottom_z=table + 0.001,
        )
        cylinder = cell.spawn(
            ObjectSpec("t/cylinder", "cylinder", dims=(0.02, 0.06)),
            [c[0], c[1] + 0.15, 0.2],
            [0, 0, 0, 1],
            bottom_z=table + 0.001,
        )
        cell.settle()
        cell.p.performCollisionDetection()
        bodies = [base, top, lean, cylinder]
        truth = scene_relations(cell.p, bodies, [cell.spec_of(b) for b in bodies])
        assert np.degrees(body_tilt(cell.p, lean, cell.spec_of(lean))) > 15.0
        assert body_tilt(cell.p, base, cell.spec_of(base)) < np.radians(1.0)
    assert truth[(base, top)] == "UD" and truth[(top, base)] == "DU"
    assert truth[(lean, base)] == "LS" and truth[(base, lean)] == "SL"
    assert truth[(top, lean)] == "NR"
    assert all(truth[(cylinder, b)] == "NR" for b in (base, top, lean))


def test_order_strategies_choose_from_the_same_plan():
    def grasp(object_id: int, rank: int) -> PlannedGrasp:
        return PlannedGrasp(Transform(), 0.03, 1.0 - rank / 10, 5, object_id, rank)

    def rank(chosen: PlannedGrasp | None) -> int:
        assert chosen is not None
        return chosen.rank

    ranked = [grasp(2, 0), grasp(0, 1), grasp(2, 2), grasp(1, 3)]  # object 3 has no grasp
    rng = np.random.default_rng(0)
    assert rank(choose_grasp(ranked, [3, 1, 0, 2], "ordered", rng)) == 3  # 3 has none: 1's best
    assert rank(choose_grasp(ranked, [0, 1, 2], "ordered", rng)) == 1
    assert rank(choose_grasp(ranked, [], "ordered", rng)) == 0  # no order: the best overall
    assert rank(choose_grasp(ranked, [3, 1], "best", rng)) == 0
    picks = {rank(choose_grasp(ranked, [], "random_object", np.random.default_rng(s))) for s in range(40)}
    assert picks == {0, 1, 3}  # each object's best grasp, never a second-best
    assert choose_grasp([], [0], "ordered", rng) is None
    # 3 rests on 1 and has no grasp: taking 1 next would drop it, so 0 (free) comes first;
    # when every object with a grasp holds another up, the order's first of them
    assert rank(choose_grasp(ranked, [3, 1, 0, 2], "ordered", rng, frozenset({1}))) == 1
    assert rank(choose_grasp(ranked, [3, 1, 2], "ordered", rng, frozenset({1, 2}))) == 3
    # ordered_safe: the same while a free object has a grasp, and none rather than a support
    assert rank(choose_grasp(ranked, [3, 1, 0, 2], "ordered_safe", rng, frozenset({1}))) == 1
    assert choose_grasp(ranked, [3, 1, 2], "ordered_safe", rng, frozenset({1, 2})) is None
    assert rank(choose_grasp(ranked, [], "ordered_safe", rng, frozenset({1, 2}))) == 0  # no order: the best


def test_objects_that_hold_another_up_come_from_the_plans_relations():
    objects = [
        {"id": 0, "relations": [{"other_id": 1, "kind": "supports"}]},
        {"id": 1, "relations": [{"other_id": 0, "kind": "supported_by"}]},
        {"id": 2, "relations": [{"other_id": 3, "kind": "leaned_on_by"}]},
        {"id": 3, "relations": [{"other_id": 2, "kind": "leans_on"}]},
        {"id": 4, "relations": []},
    ]
    assert holding_up(objects) == {0, 2}


def test_objects_per_scene_range_is_drawn_per_round():
    assert parse_objects_per_scene("5-8") == (5, 8) and parse_objects_per_scene("6") == (6, 6)
    for bad in ("8-5", "0", "x"):
        with pytest.raises(argparse.ArgumentTypeError):
            parse_objects_per_scene(bad)
    counts = [objects_in_round((5, 8), 0, r) for r in range(40)]
    assert set(counts) == {5, 6, 7, 8}
    assert counts == [objects_in_round((5, 8), 0, r) for r in range(40)]  # the same for every planner
    assert objects_in_round((6, 6), 0, 3) == 6


def test_the_stack_tops_trials_execute_each_tops_grasps(tmp_path) -> None:
    """``client.sim.stack_tops`` end to end on three scenes: a plan per view, the top's
    grasps executed from one saved state, the summary's counts adding up."""
    assert stack_tops.main(["--scenes", "3", "--grasps", "2", "--out", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "stack_tops.json").read_text())
    scenes, summary = report["scenes"], {row["kind"]: row for row in report["summary"]}
    assert len(scenes) == 3 and summary["all"]["scenes"] == 3
    assert sum(summary[kind]["scenes"] for kind in stack_tops.KINDS) == 3
    for scene in scenes:
        assert scene["kind"] in stack_tops.KINDS and len(scene["trials"]) <= 2
        for trial in scene["trials"]:
            assert trial["outcome"] in {"success", "slipped", "collision"}
            assert 0.0 <= trial["p_success"] <= 1.0 and 0.0 < trial["depth_m"] <= SampleParams().contact_depth + 1e-9
            assert 0.0 <= trial["approach_tilt_deg"] <= 180.0 and 0.0 <= trial["closing_tilt_deg"] <= 90.0
            off_sides = trial["closing_off_sides_deg"]
            assert (off_sides is None) == (scene["kind"] == "cylinder")
            assert off_sides is None or 0.0 <= off_sides <= 45.0
            # the grasps close above the base, or at most a fingertip's reach below its top from the side
            assert trial["fingertips_above_base_mm"] > -100.0
    tried = [s for s in scenes if s["trials"]]
    # every grasp tried is in exactly one pose class
    by_pose = summary["all"]["by_pose"]
    assert set(by_pose) == set(stack_tops.POSE_CLASSES)
    assert sum(c["tried"] for c in by_pose.values()) == summary["all"]["all_tried"]
    assert sum(c["success"] for c in by_pose.values()) == summary["all"]["all_success"]
    for name, pose in by_pose.items():  # the ranking's figures of each class, from its own trials
        mine = [t for s in tried for t in s["trials"] if stack_tops.pose_class(t) == name]
        held = [t["p_success"] for t in mine if t["outcome"] == "success"]
        assert pose["mean_p_held"] == (round(float(np.mean(held)), 3) if held else None)
        heights = [t["fingertips_above_base_mm"] for t in mine]
        assert pose["median_fingertips_above_base_mm"] == (round(float(np.median(heights)), 1) if heights else None)
    assert summary["all"]["best_tried"] == len(tried)
    assert summary["all"]["best_success"] == sum(s["trials"][0]["outcome"] == "success" for s in tried)
    # the random valid candidate, one attempt per scene where the top has one
    baseline = [s["random"] for s in scenes if s.get("random") is not None]
    assert summary["all"]["random_tried"] == len(baseline) and summary["all"]["random_success"] == baseline.count(
        "success"
    )
    assert "| all | 3 |" in (tmp_path / "stack_tops.md").read_text()
