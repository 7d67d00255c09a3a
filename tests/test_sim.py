"""The Baxter cell (client/sim) and the planning client, headless and on fixed seeds.

The benchmark test runs real rounds (floating gripper, tiny scenes) against the
suite's real server on loopback and checks that grasps were executed and measured,
not that they succeeded. The suite's server takes at most 20,000 points and 1 MiB
bodies, so the cloud is thinned client-side (``--max-points``).
"""

from __future__ import annotations

import json
import signal
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

# The cell needs the sim extra, which `make test` installs: a missing package
# is a failure here, not a skip.
from client import plan_cli
from client.bench import cli as bench_cli
from client.graspd_client import PlanError
from client.local_server import graspd_command
from client.planning import PlanningClient, load_cloud
from client.sim import assets
from client.sim.assets import MAX_WIDTH, T_gripperbase_grasp
from client.sim.simulation import BaxterCell, CellConfig
from service.core.cloud_io import write_pcd, write_ply
from service.core.transform import Transform
from service.scenes import synthetic


@pytest.fixture(scope="module")
def cell():
    with BaxterCell(CellConfig(gripper="floating", objects_per_scene=3)) as cell:
        yield cell


def test_floating_gripper_puts_its_fingertips_at_the_grasp_frame(cell) -> None:
    cell.clear()
    approach, closing = np.array([0.0, 0.0, -1.0]), np.array([0.0, 1.0, 0.0])
    T_world_grasp = Transform(
        Rotation.from_matrix(np.column_stack([approach, closing, np.cross(approach, closing)])),
        cell.config.center + [0.0, 0.0, 0.05],
    )
    hand = cell.hand
    assert hand.go_to(T_world_grasp * T_gripperbase_grasp.inverse())
    tips = [
        np.asarray(cell.p.getLinkState(hand.body, link[1], computeForwardKinematics=True)[4])
        for link in (hand.left_links, hand.right_links)
    ]
    in_grasp = T_world_grasp.inverse().apply(np.array(tips))
    # tip links sit 5 mm behind the fingertips, one on each side of the closing axis, at z = 0
    assert np.allclose(in_grasp[:, 0], -0.00515, atol=1e-3) and np.allclose(in_grasp[:, 2], 0.0, atol=1e-4)
    assert in_grasp[0, 1] * in_grasp[1, 1] < 0
    gap = cell.p.getClosestPoints(
        hand.body, hand.body, 1.0, linkIndexA=hand.left_links[1], linkIndexB=hand.right_links[1]
    )[0][8]
    assert gap == pytest.approx(MAX_WIDTH, abs=1e-3)
    hand.park()


def test_scenes_are_reproducible(cell) -> None:
    def build(seed: int):
        placed = cell.reset_scene("pile", np.random.default_rng([seed, 0]))
        return [o.spec.name for o in placed], np.array(list(cell.positions().values()))

    names_a, positions_a = build(3)
    names_b, positions_b = build(3)
    assert names_a == names_b and len(names_a) >= 1
    assert np.allclose(positions_a, positions_b, atol=1e-6)


def test_camera_cloud_is_in_the_base_frame(cell) -> None:
    cell.reset_scene("stacked", np.random.default_rng(0))
    observation = cell.observe(np.random.default_rng(0))
    table = observation.points[observation.body_ids == cell.table]
    assert len(table) > 10_000
    assert np.median(table[:, 2]) == pytest.approx(
        cell.config.table_top_z, abs=2e-3
    )  # the table top, seen through the D415
    assert cell.hand.body not in set(np.unique(observation.body_ids))  # self-filtered


def test_a_rolling_object_is_steadied_before_the_next_observation(cell) -> None:
    cell.clear()
    box = assets.PROCEDURAL[0]
    body = cell.spawn(box, [0.65, 0.0, 0.0], [0, 0, 0, 1], bottom_z=cell.config.table_top_z + 0.001)
    cell.settle()
    assert cell.moving() == []
    cell.p.resetBaseVelocity(body, [1.0, 0.0, 0.0], [0.0, 0.0, 0.0])  # pushed: it slides on for ~0.13 s
    before = cell.steadied
    cell.settle(max_s=0.05, min_s=0.0)  # too short, and not asked to steady it
    assert cell.moving() == [body] and cell.steadied == before
    cell.settle(max_s=0.05, min_s=0.0, steady=True)
    assert cell.moving() == [] and cell.steadied == before + 1
    cell.clear()


def test_held_out_objects_exist_and_are_separate() -> None:
    names = {s.name for s in assets.all_objects()}
    assert set(assets.HELD_OUT) <= names
    assert {s.name for s in assets.object_set("train")}.isdisjoint(assets.HELD_OUT)
    assert len(assets.object_set("held_out")) == len(assets.HELD_OUT)


def test_sim_benchmark_executes_and_measures_grasps(server, tmp_path) -> None:
    out = tmp_path / "sim"
    code = bench_cli.main(
        [
            "sim",
            "--scene",
            "pile",
            "--rounds",
            "1",
            "--objects-per-scene",
            "2",
            "--seed",
            "1",
            "--planners",
            "default,random",
            "--grpc",
            server.grpc_target,
            "--max-points",
            "15000",
            "--images",
            "1",
            "--quiet",
            "--out",
            str(out),
        ]
    )
    assert code == 0
    report = json.loads((out / "results.json").read_text())
    attempts = report["attempts"]
    assert {row["planner"] for row in attempts} == {"default", "random"}
    for row in attempts:
        assert row["outcome"] in {"success", "slipped", "collision", "unreachable"}
        assert row["plan_ms"] > 0 and row["points_sent"] <= 15000 and row["candidates"] >= 1
        assert row["object"] is None or 0.0 < row["width_from_above"] < 0.5  # every built-in object has a hull
    assert any(
        row["sim_s"] > 1.0 for row in attempts
    )  # at least one grasp really executed (approach, close, lift, carry)
    for name in ("default", "random"):
        summary = report["summary"][name]
        assert summary["attempts"] >= 1 and 0.0 <= summary["success_rate"] <= 1.0 and summary["objects_placed"] >= 1
    assert len((out / "attempts.jsonl").read_text().splitlines()) == len(attempts)
    markdown = (out / "summary.md").read_text()
    assert "| default |" in markdown
    assert (out / "summary.png").stat().st_size > 0 and (out / "timing.png").stat().st_size > 0
    # the fitting objects' attempts by the grasp's opening: each counted once
    for name in ("default", "random"):
        by_width = report["summary"][name]["by_width"]
        split = by_width["fits_by_opening"]
        assert sum(x["attempts"] for x in split.values()) == by_width["fits"]["attempts"]
    assert "by the grasp's planned opening" in markdown
    # rewritten from results.json alone, running nothing: the same summary
    (out / "summary.md").unlink()
    assert bench_cli.main(["sim", "--resummarize", "--out", str(out)]) == 0
    assert (out / "summary.md").read_text() == markdown
    assert list((out / "images").glob("default_round000_attempt00.png"))


def test_planning_client_loads_files_and_retries(server, tmp_path) -> None:
    points = np.random.default_rng(0).uniform(-0.1, 0.1, (50, 3)).astype(np.float32)
    for name, data in (("c.ply", write_ply(points)), ("c.pcd", write_pcd(points))):
        (tmp_path / name).write_bytes(data)
        assert np.allclose(load_cloud(tmp_path / name)[0], points)
    np.save(tmp_path / "c.npy", points)
    assert np.allclose(load_cloud(tmp_path / "c.npy")[0], points)
    assert np.allclose(load_cloud(points.astype(np.float64))[0], points)

    # Nothing listens on port 1: refused connections are retried with back-off, then UNAVAILABLE.
    for nowhere in ("127.0.0.1:1", "http://127.0.0.1:1"):
        sleeps: list[float] = []
        with (
            PlanningClient(nowhere, retries=2, backoff_s=0.1, sleep=sleeps.append) as client,
            pytest.raises(PlanError, match="UNAVAILABLE"),
        ):
            client.plan(points)
        assert sleeps == [0.1, 0.2]
    # The server's INVALID_ARGUMENT is raised at once.
    for target in (server.grpc_target, server.http_url):
        sleeps = []
        with (
            PlanningClient(target, retries=2, backoff_s=0.1, sleep=sleeps.append) as client,
            pytest.raises(PlanError, match="INVALID_ARGUMENT"),
        ):
            client.plan(points, {"voxel_size": -1.0})
        assert sleeps == []


def test_plan_cli_prints_and_saves(server, tmp_path, capsys) -> None:
    cloud = synthetic.render_point_cloud(synthetic.single_box()).points_world
    np.save(tmp_path / "scene.npy", cloud[:: max(1, len(cloud) // 15000)])
    code = plan_cli.main(
        [str(tmp_path / "scene.npy"), "--server", server.http_url, "--json", str(tmp_path / "plan.json"), "--top", "3"]
    )
    assert code == 0
    saved = json.loads((tmp_path / "plan.json").read_text())
    assert saved["grasps"], "the single box gets grasps"
    assert "grasps" in capsys.readouterr().out
    assert "p_success" in [column.header for column in plan_cli.grasp_table(saved).columns]


def test_plan_cli_lists_the_declined_objects_with_their_reasons() -> None:
    response = {
        "objects": [
            {"id": 0, "declined": ""},
            {"id": 1, "declined": "wider than the gripper opening (9.0 cm narrowest vs 5.8 cm)"},
        ]
    }
    reason = "wider than the gripper opening (9.0 cm narrowest vs 5.8 cm)"
    assert plan_cli.declined_lines(response) == [f"object 1: {reason}"]


def test_a_round_without_a_grasp_records_why(server, tmp_path) -> None:
    """Every object declined (no grasp can reach p_success 0.999): the round ends with
    no grasp, and the round and the summary say it was BELOW_MIN_P_SUCCESS."""
    out = tmp_path / "declined"
    argv = ["sim", "--scene", "single", "--rounds", "1", "--seed", "1", "--planners", "default"]
    argv += ["--grpc", server.grpc_target, "--max-points", "15000", "--quiet", "--out", str(out)]
    assert bench_cli.main([*argv, "--plan-options", '{"decline": {"min_p_success": 0.999}}']) == 0
    report = json.loads((out / "results.json").read_text())
    (round_row,) = report["rounds"]
    assert round_row["end"] == "no_grasp" and round_row["attempts"] == 0
    assert round_row["no_grasp_why"] == ["BELOW_MIN_P_SUCCESS"]
    assert report["summary"]["default"]["no_grasp_why"] == {"BELOW_MIN_P_SUCCESS": 1}
    assert "(no grasp: BELOW_MIN_P_SUCCESS 1)" in (out / "summary.md").read_text()


def test_a_terminated_benchmark_stops_the_server_it_started(tmp_path) -> None:
    command = [*graspd_command(), "bench", "sim", "--rounds", "50", "--images", "0", "--quiet", "--out", str(tmp_path)]
    bench = subprocess.Popen(command, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    children: list[int] = []
    try:
        deadline = time.monotonic() + 180  # its server ready and a round under way
        while time.monotonic() < deadline and bench.poll() is None and not (tmp_path / "attempts.jsonl").exists():
            time.sleep(0.5)
        assert bench.poll() is None, bench.stderr.read() if bench.stderr else ""
        children = [int(pid) for pid in Path(f"/proc/{bench.pid}/task/{bench.pid}/children").read_text().split()]
        assert children, "the benchmark started no server"
        bench.send_signal(signal.SIGTERM)
        assert bench.wait(timeout=60) == 128 + signal.SIGTERM
    finally:
        if bench.poll() is None:
            bench.kill()
    deadline = time.monotonic() + 30
    while time.monotonic() < deadline and any(Path(f"/proc/{pid}").exists() for pid in children):
        time.sleep(0.2)
    assert not [pid for pid in children if Path(f"/proc/{pid}").exists()], "its server outlived it"
