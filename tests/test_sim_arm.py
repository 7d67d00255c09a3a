"""The whole Baxter in the cell: IK to convergence, reach planning, the fallback through a
plan's grasps and the measured execution, on real PyBullet physics (headless).

Scripted grasps on a procedural box at known poses: one the left arm reaches from above,
one a metre beyond the table that no arm reaches, one whose path to the pre-grasp runs
through another body.
"""

from __future__ import annotations

import json

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from client.bench import cli as bench_cli
from client.sim import assets
from client.sim.assets import ObjectSpec, T_gripperbase_grasp
from client.sim.benchmark import first_reachable, merged_options, reach_limit_options, with_reach_limit
from client.sim.kinematics import CONVERGED, ArmKinematics, pose_error
from client.sim.planners import PlannedGrasp, fallback_order
from client.sim.simulation import BAXTER_REACH, HOME, ArmHand, BaxterCell, CellConfig
from service.core.transform import Transform

BOX = ObjectSpec("procedural/arm_test_box", "box", dims=(0.04, 0.04, 0.06), color=(0.8, 0.3, 0.2, 1.0))


@pytest.fixture(scope="module")
def cell():
    with BaxterCell(CellConfig(gripper="arm")) as cell:
        yield cell


def top_down(position: np.ndarray | list[float]) -> Transform:
    """A grasp frame approaching straight down, closing along world y."""
    approach, closing = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
    return Transform(Rotation.from_matrix(np.column_stack([approach, closing, np.cross(approach, closing)])), position)


def box_on_table(cell: BaxterCell, x: float, y: float) -> tuple[int, Transform]:
    """A fresh scene with the box standing at (x, y), and a top-down grasp 2 cm below its top."""
    cell.clear()
    cell.hand.park()
    body = cell.spawn(BOX, [x, y, 0.0], [0.0, 0.0, 0.0, 1.0], bottom_z=cell.config.table_top_z + 0.001)
    cell.settle()
    return body, top_down([x, y, cell.config.table_top_z + 0.04])


def test_ik_converges_far_below_the_reach_tolerance_without_touching_the_robot() -> None:
    kinematics = ArmKinematics(assets.baxter_urdf())
    try:
        T_world_end = top_down([0.65, 0.05, -0.11]) * T_gripperbase_grasp.inverse()
        solution = kinematics.solve("left", T_world_end, (HOME["left"],))
        assert solution.converged(CONVERGED) and solution.limit_margin_rad > 0
        assert pose_error(kinematics.fk("left", solution.q), T_world_end).within(CONVERGED)
        far = kinematics.solve("left", Transform(T_world_end.rotation, [1.6, 0.0, -0.1]), (HOME["left"],))
        assert not far.converged(ArmHand.REACH_TOL)
    finally:
        kinematics.close()


def test_a_reachable_grasp_is_executed_at_the_planned_pose(cell) -> None:
    body, T_world_grasp = box_on_table(cell, 0.65, 0.05)
    plan = cell.plan_reach(T_world_grasp, body)
    assert plan.reach is not None and plan.reach.arm == "left"  # the arm on the grasp's side
    assert plan.reach.ik.converged(ArmHand.REACH_TOL)
    outcome = cell.execute(T_world_grasp, body, plan.reach)
    assert outcome.outcome == "success" and outcome.arm == "left"
    execution = outcome.execution
    assert execution is not None and execution.pose_error is not None
    assert execution.pose_error.position_mm < 3.0 and execution.pose_error.angle_deg < 2.0
    assert np.rad2deg(execution.limit_margin_rad) > 1.0
    assert execution.arm_contacts == set()


def test_an_unreachable_grasp_is_refused_before_anything_moves(cell) -> None:
    body, _ = box_on_table(cell, 0.65, 0.0)
    T_far = top_down([1.6, 0.0, cell.config.table_top_z + 0.04])  # a metre past the table
    joints = cell.hand.joints_now("left")
    plan = cell.plan_reach(T_far, body)
    assert plan.reach is None and plan.failures == ("ik",) * 4  # both jaw orientations, both arms
    assert np.allclose(cell.hand.joints_now("left"), joints)
    steps = cell.sim_steps
    assert cell.attempt(T_far, body).outcome == "unreachable" and cell.sim_steps == steps


def test_a_path_through_another_body_is_a_collision(cell) -> None:
    body, T_world_grasp = box_on_table(cell, 0.65, 0.05)
    # A slab hanging over the box, where the hand passes on its way down (not stepped: it stays there).
    slab = ObjectSpec("procedural/arm_test_slab", "box", dims=(0.3, 0.3, 0.02), color=(0.2, 0.2, 0.8, 1.0))
    cell.spawn(slab, [0.65, 0.05, cell.config.table_top_z + 0.22], [0.0, 0.0, 0.0, 1.0])
    plan = cell.plan_reach(T_world_grasp, body)
    assert plan.reach is None and "collision" in plan.failures


def test_the_fallback_executes_the_first_reachable_grasp(cell) -> None:
    body, T_world_grasp = box_on_table(cell, 0.65, -0.05)
    observation = cell.observe(np.random.default_rng(0))
    far = PlannedGrasp(top_down([1.6, 0.0, -0.11]), 0.04, 0.9, 5, 0, 0)
    near = PlannedGrasp(T_world_grasp, 0.04, 0.8, 5, 0, 1)
    search = first_reachable(cell, observation, [far, near], limit=5)
    assert search.grasp is near and search.target == body and search.reach is not None
    assert search.columns() == {"grasps_tried": 2, "ik_tries": 5, "reach_failures": {"ik": 4}, "fallback": 1}
    assert search.reach.arm == "right"
    assert cell.execute(search.grasp.T_world_grasp, search.target, search.reach).outcome == "success"
    # Bounded: with only the unreachable one allowed, nothing is found and the choice is kept.
    cell.clear()
    none = first_reachable(cell, observation, [far, near], limit=1)
    assert none.reach is None and none.grasp is far and none.columns()["fallback"] is None


def grasp(object_id: int, rank: int) -> PlannedGrasp:
    return PlannedGrasp(Transform(), 0.04, 1.0 - rank / 10, 5, object_id, rank)


def test_fallback_order_follows_the_ranking_and_the_pick_order() -> None:
    grasps = [grasp(2, 0), grasp(1, 1), grasp(2, 2), grasp(3, 3), grasp(1, 4)]
    rng = np.random.default_rng(0)
    assert [g.rank for g in fallback_order(grasps, grasps[0], [], "best", rng)] == [1, 2, 3, 4]
    # ordered: the chosen object's other grasps, then the next objects in the pick order; 3 is not safe yet
    chosen = grasps[1]
    assert [g.rank for g in fallback_order(grasps, chosen, [1, 2], "ordered", rng)] == [4, 0, 2]
    # ... those that hold nothing up first: 2 supports another, so 3 (later in the order) comes before it
    holding = frozenset({2})
    assert [g.rank for g in fallback_order(grasps, chosen, [1, 2, 3], "ordered", rng, holding)] == [4, 3, 0, 2]
    assert [g.rank for g in fallback_order(grasps, chosen, [1, 2, 3], "ordered_safe", rng, holding)] == [4, 3]
    # random: every other grasp once, and the round's own draws as without it
    a, b = np.random.default_rng([1, 2]), np.random.default_rng([1, 2])
    shuffled = fallback_order(grasps, grasps[0], [], "random", a)
    assert sorted(g.rank for g in shuffled) == [1, 2, 3, 4]
    assert a.integers(1 << 30) == b.integers(1 << 30)


def test_the_arm_benchmark_records_the_execution(server, tmp_path) -> None:
    out = tmp_path / "arm"
    argv = ["sim", "--scene", "single", "--rounds", "1", "--seed", "1", "--planners", "default", "--gripper", "arm"]
    argv += ["--grpc", server.grpc_target, "--max-points", "15000", "--images", "0", "--quiet", "--out", str(out)]
    assert bench_cli.main(argv) == 0
    report = json.loads((out / "results.json").read_text())
    rows = report["attempts"]
    assert rows and all(row["grasps_tried"] >= 1 and row["ik_tries"] >= 1 for row in rows)
    for row in rows:
        assert row["outcome"] in {"success", "slipped", "unreachable", "off_pose"}
        reached = row["outcome"] != "unreachable"
        assert (row["pose_error_mm"] is not None) == reached and (row["arm"] is not None) == reached
        if reached:
            assert row["ik_residual_mm"] < ArmHand.REACH_TOL.position_mm and row["joint_limit_margin_deg"] > 0
            assert row["target_moved_mm"] >= 0.0
    execution = report["summary"]["default"]["execution"]
    assert execution["attempts_at_the_grasp"] == sum(row["pose_error_mm"] is not None for row in rows)
    assert "| at the grasp | pose error mm |" in (out / "summary.md").read_text()
    # the arm asked for its own reach limit, and every grasp it was given keeps to it
    assert report["settings"]["reach_limit"] == BAXTER_REACH
    axis = np.asarray(BAXTER_REACH["approach_axis"], float)
    for row in rows:
        approach = Rotation.from_quat(row["quat_xyzw"]).as_matrix()[:, 0]
        angle = np.degrees(np.arccos(np.clip(approach @ axis / np.linalg.norm(axis), -1, 1)))
        assert angle <= float(BAXTER_REACH["max_approach_angle_deg"]) + 1e-6, row


def test_the_reach_limit_goes_under_sampling_and_the_requests_own_options_win() -> None:
    assert reach_limit_options("auto", "floating") is None and reach_limit_options("none", "arm") is None
    assert reach_limit_options("auto", "arm") == reach_limit_options("baxter", "floating") == BAXTER_REACH
    merged = with_reach_limit({"seed": 3, "sampling": {"max_approach_angle_deg": 20}}, BAXTER_REACH)
    assert merged["seed"] == 3
    assert merged["sampling"] == {**BAXTER_REACH, "max_approach_angle_deg": 20}
    assert with_reach_limit({"seed": 3}, None) == {"seed": 3}
    # a planner's own options over these: its own win, a group both set is merged key by key
    own = {"scorer": "success", "sampling": {"proposal_weight": 0.7, "max_approach_angle_deg": 30}}
    planner = merged_options(merged, own)
    assert planner["seed"] == 3 and planner["scorer"] == "success"
    assert planner["sampling"] == {**BAXTER_REACH, "max_approach_angle_deg": 30, "proposal_weight": 0.7}
    assert merged["sampling"]["max_approach_angle_deg"] == 20  # the bench's options are left as they were
