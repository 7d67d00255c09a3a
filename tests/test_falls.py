"""Why objects fell (``client.sim.falls``): a scripted box on a box in PyBullet, planned by
the real server on loopback, the base picked from under the tall box on it; the order of
the causes on their own; and the ordered planner taking the next safe object after a failure."""

from __future__ import annotations

import copy
import json
from pathlib import Path

import numpy as np
import pytest
from loopback import TEST_MAX_POINTS
from scipy.spatial.transform import Rotation

from client.planning import PlanningClient, load_cloud
from client.sim import benchmark, falls
from client.sim.assets import ObjectSpec
from client.sim.planners import (
    PlannedGrasp,
    PlannerResult,
    ServicePlanner,
    holding_up,
    next_object_after_failure,
    segment_centroid,
)
from client.sim.simulation import BaxterCell, CellConfig, GraspOutcome
from service.core.transform import Transform

RED, BLUE = (0.8, 0.2, 0.2, 1.0), (0.2, 0.3, 0.9, 1.0)


@pytest.fixture(scope="module")
def picked_from_under(server):
    """The base of a stack picked while a tall box stands on it: everything ``fall_causes`` takes."""
    with PlanningClient(server.grpc_target, timeout=30.0) as client, BaxterCell(CellConfig(), ()) as cell:
        c, table = cell.config.center, cell.config.table_top_z
        base = cell.spawn(ObjectSpec("t/base", "box", dims=(0.04, 0.14, 0.04), color=RED), [*c[:2], 0.2], [0, 0, 0, 1])
        cell.p.resetBasePositionAndOrientation(base, [*c[:2], table + 0.021], [0, 0, 0, 1])
        top = cell.spawn(
            ObjectSpec("t/top", "box", dims=(0.025, 0.025, 0.10), color=BLUE),
            [c[0], c[1] + 0.02, 0.3],
            Rotation.from_euler("z", 0.5).as_quat(),
            bottom_z=cell.p.getAABB(base)[1][2] + 0.002,
        )
        cell.settle()
        rng = np.random.default_rng(0)
        observation = cell.observe(rng)
        options = {"max_grasps": 200, "decline": {"min_p_success": 0}}
        planner = ServicePlanner(
            client, options=options, workspace=cell.config.workspace, max_points=TEST_MAX_POINTS, send_rgb=True
        )
        planned = planner(observation, rng)
        assert not planned.error, planned.error
        on_base = [
            g
            for g in (planned.grasp, *planned.fallbacks)
            if g is not None and benchmark.target_body(observation, g, cell.object_bodies()) == base
        ]
        assert on_base, planned.extra["objects"]
        truth = benchmark.scene_truth(cell, base)
        before = cell.positions()
        outcome = cell.execute(on_base[0].T_world_grasp, base)
        fallen = set(cell.remove_fallen())
        after = cell.positions()
        fell = [b for b in before if b not in outcome.held and (b in fallen or before[b][2] - after[b][2] > 0.02)]
        return {
            "observation": observation,
            "planned": planned,
            "grasp": on_base[0],
            "base": base,
            "top": top,
            "truth": truth,
            "before": before,
            "outcome": outcome,
            "fell": fell,
        }


def causes(run: dict, planned: PlannerResult | None = None, outcome: GraspOutcome | None = None) -> dict:
    return benchmark.fall_causes(
        run["observation"],
        planned or run["planned"],
        run["grasp"],
        run["base"],
        outcome or run["outcome"],
        run["before"],
        run["fell"],
        run["truth"],
    )


def test_the_planner_sends_the_views_colours_with_its_points() -> None:
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3))
    colours = np.random.default_rng(1).uniform(0, 1, (50, 3))
    sent, rgb = load_cloud((points, colours))
    assert np.allclose(sent, points, atol=1e-6)
    assert rgb is not None and rgb.dtype == np.uint8 and np.abs(rgb / 255.0 - colours).max() <= 0.5 / 255 + 1e-9
    with pytest.raises(ValueError, match="50 points but 49 colours"):
        load_cloud((points, colours[:49]))


def test_the_box_on_the_picked_base_falls_and_the_plan_knew_it_rested_there(picked_from_under) -> None:
    run = picked_from_under
    assert run["truth"][(run["base"], run["top"])] == "UD"  # the base supports the top
    assert run["outcome"].success and run["outcome"].held == [run["base"]]
    assert run["fell"] == [run["top"]]
    assert causes(run) == {run["top"]: "order_ignored"}


def test_a_plan_that_missed_the_support_is_a_wrong_relation(picked_from_under) -> None:
    run = picked_from_under
    planned = copy.deepcopy(run["planned"])
    for o in planned.extra["objects"]:
        o["relations"] = []
    assert causes(run, planned=planned) == {run["top"]: "wrong_relation"}


def test_a_segment_holding_both_bodies_is_a_merge(picked_from_under) -> None:
    run = picked_from_under
    planned = copy.deepcopy(run["planned"])
    segment = next(o for o in planned.extra["objects"] if int(o["id"]) == run["grasp"].object_id)
    segment["box"]["extent"] = {"x": 1.0, "y": 1.0, "z": 1.0}  # now it holds the top's points too
    assert causes(run, planned=planned) == {run["top"]: "merged_segment"}


def test_what_the_approach_moved_is_the_approach(picked_from_under) -> None:
    run = picked_from_under
    pushed = copy.copy(run["outcome"])
    pushed.positions_at_close = {b: p + np.array([0.0, 0.01, 0.0]) for b, p in run["before"].items()}
    assert causes(run, outcome=pushed) == {run["top"]: "approach"}
    touched = GraspOutcome("collision", target=run["base"])
    assert causes(run, outcome=touched) == {run["top"]: "approach"}


def test_the_first_cause_that_holds_wins() -> None:
    assert falls.fall_cause(moved_before_close=0.01, merged=True, rested_on_target=True, plan_knew=False) == "approach"
    assert falls.fall_cause(moved_before_close=0.001, merged=True, rested_on_target=True, plan_knew=False) == (
        "merged_segment"
    )
    assert falls.fall_cause(moved_before_close=None, merged=False, rested_on_target=True, plan_knew=False) == (
        "wrong_relation"
    )
    assert falls.fall_cause(moved_before_close=0.0, merged=False, rested_on_target=False, plan_knew=True) == "grasp"


def test_points_in_a_turned_box() -> None:
    turn = Rotation.from_euler("z", 45, degrees=True).as_matrix()
    box = {"center": {"x": 1.0, "y": 0.0, "z": 0.0}, "rotation": turn.ravel().tolist()}
    box["extent"] = {"x": 0.2, "y": 0.02, "z": 0.02}
    along_axis = np.array([1.0, 0.0, 0.0]) + 0.09 * turn[:, 0]
    across = np.array([1.0, 0.0, 0.0]) + 0.09 * turn[:, 1]
    assert falls.points_in_box(np.array([along_axis, across, [1.0, 0.0, 0.0]]), box).tolist() == [True, False, True]


def test_a_body_in_two_boxes_is_in_pieces() -> None:
    """A body whose observed points the plan's boxes hold 60 / 40: two segments cover it;
    a box with 10% of them does not count (the bench's 20% split criterion)."""
    points = np.stack([np.linspace(0.0, 0.1, 100), np.zeros(100), np.zeros(100)], axis=1)
    body_ids = np.full(100, 7)

    def box(lo: float, hi: float) -> dict:
        center = {"x": (lo + hi) / 2, "y": 0.0, "z": 0.0}
        return {
            "center": center,
            "rotation": np.eye(3).ravel().tolist(),
            "extent": {"x": hi - lo, "y": 0.01, "z": 0.01},
        }

    whole = [{"id": 0, "box": box(-0.001, 0.101)}]
    pieces = [{"id": 0, "box": box(-0.001, 0.0595)}, {"id": 1, "box": box(0.0605, 0.101)}]
    sliver = [{"id": 0, "box": box(-0.001, 0.0895)}, {"id": 1, "box": box(0.0905, 0.101)}]
    assert falls.segments_covering(points, body_ids, 7, whole) == 1
    assert falls.segments_covering(points, body_ids, 7, pieces) == 2
    assert falls.segments_covering(points, body_ids, 7, sliver) == 1
    assert falls.segments_covering(points, body_ids, 8, whole) == 0


def test_the_bench_records_each_fall_with_its_cause(server, tmp_path: Path) -> None:
    out = tmp_path / "stacked"
    argv = ["--scene", "stacked", "--rounds", "1", "--objects-per-scene", "5", "--planners", "score_first"]
    argv += [
        "--grpc",
        server.grpc_target,
        "--rgb",
        "--max-points",
        str(TEST_MAX_POINTS),
        "--out",
        str(out),
        "--images",
        "0",
        "--quiet",
    ]
    assert benchmark.main(argv) == 0
    report = json.loads((out / "results.json").read_text())
    assert report["settings"]["rgb"] is True
    assert set(report["settings"]["model_versions"]["score_first"]) >= {"graspd", "scorer", "shape_classifier"}
    summary = report["summary"]["score_first"]
    rows = report["attempts"]
    assert sum(len(row["fall_causes"]) for row in rows if "fall_causes" in row) == summary["fell"]
    assert sum(summary["fall_causes"].values()) == summary["fell"]
    assert set(summary["fall_causes"]) <= set(falls.FALL_CAUSES)
    assert summary["rounds_with_a_fall"] == int(summary["fell"] > 0)
    attempts = [row for row in rows if "outcome" in row]
    assert attempts and all(row["target_segments"] >= (row["object"] is not None) for row in attempts)
    # What fell and what was aimed at, by kind: the stacked scenes hold boxes, cylinders and pyramids only.
    assert all(len(row["fell_kinds"]) == len(row["fell_objects"]) for row in attempts)
    assert sum(summary["fell_by_kind"].values()) == summary["fell"]
    assert sum(summary["attempts_by_kind"].values()) == sum(row["object"] is not None for row in attempts)
    assert set(summary["attempts_by_kind"]) <= {"box", "cylinder", "pyramid"}
    assert summary["successes_by_kind"].keys() <= summary["attempts_by_kind"].keys()


def _grasp(object_id: int, rank: int) -> PlannedGrasp:
    return PlannedGrasp(Transform(), 0.04, 1.0 - rank / 10, 5, object_id, rank)


def _plan(
    chosen: PlannedGrasp,
    fallbacks: list[PlannedGrasp],
    centroids: dict[int, list[float]],
    relations: dict[int, list[dict]] | None = None,
) -> PlannerResult:
    objects = [
        {"id": i, "centroid": dict(zip("xyz", c, strict=True)), "relations": (relations or {}).get(i, [])}
        for i, c in centroids.items()
    ]
    return PlannerResult(chosen, fallbacks=fallbacks, extra={"objects": objects}, holding=holding_up(objects))


def test_after_a_failure_the_ordered_planner_takes_the_next_safe_object() -> None:
    # ordered fallbacks: the chosen object's other grasps, then the next object in the pick order
    next_safe = _grasp(5, 2)
    plan = _plan(_grasp(2, 0), [_grasp(2, 1), next_safe], {2: [0.60, 0.0, -0.10], 5: [0.70, 0.05, -0.10]})
    failed_here = np.array([0.61, 0.01, -0.10])  # the failed attempt's segment, seen again 1.4 cm away
    assert next_object_after_failure(plan, failed_here) is next_safe
    assert next_object_after_failure(plan, np.array([0.40, 0.0, -0.10])) is None  # another object: as planned
    assert next_object_after_failure(plan, None) is None  # no failure
    holds_up = _plan(
        _grasp(2, 0),
        [_grasp(2, 1), next_safe],
        {2: [0.60, 0.0, -0.10], 5: [0.70, 0.05, -0.10]},
        relations={5: [{"other_id": 7, "kind": "supports"}]},
    )
    assert next_object_after_failure(holds_up, failed_here) is None  # 5 holds another up: not safe
    only_it = _plan(_grasp(2, 0), [_grasp(2, 1)], {2: [0.60, 0.0, -0.10]})
    assert next_object_after_failure(only_it, failed_here) is None  # nothing else safe: try it again
    assert segment_centroid(plan, 5) == pytest.approx([0.70, 0.05, -0.10])
    assert segment_centroid(plan, 9) is None
