"""Helper processes that take a share of a plan's per-object work: the same plans, bit for
bit, whoever works out which object; a helper that dies costs no plan."""

from __future__ import annotations

import multiprocessing
import os
import signal
from functools import partial
from pathlib import Path

import numpy as np
import pytest
from loopback import READY_TIMEOUT_S, TEST_MAX_POINTS, table_scene
from plan_fingerprint import fingerprints

from client.graspd_client import GrpcClient, RestClient
from client.local_server import LocalServer
from service.core.params import PlanOptions, SampleParams, ScoreParams, Target
from service.core.transform import Transform
from service.pipeline.object_workers import ObjectWorkers, split_by_cost
from service.pipeline.run import plan
from service.runtime.model_slots import default_selection, load_models
from service.scenes import synthetic
from service.serving.rest.schema import plan_to_rest


@pytest.fixture(scope="module")
def workers():
    helpers = ObjectWorkers(1)
    helpers.start()
    try:
        yield helpers
    finally:
        helpers.close()


def test_split_by_cost_balances_and_keeps_order() -> None:
    assert split_by_cost([5.0, 1.0, 4.0, 2.0, 3.0], 2) == [[0, 1, 3], [2, 4]]  # 8 and 7
    assert split_by_cost([1.0, 1.0, 1.0], 3) == [[0], [1], [2]]
    assert split_by_cost([], 2) == [[], []]
    shares = split_by_cost([float(c) for c in range(1, 30)], 3)
    assert sorted(i for share in shares for i in share) == list(range(29))
    assert all(share == sorted(share) for share in shares)


def test_run_returns_results_in_task_order(workers: ObjectWorkers) -> None:
    tasks = [partial(np.arange, n) for n in (7, 3, 9, 1, 4)]
    results = workers.run(tasks, [7, 3, 9, 1, 4])
    assert [len(r) for r in results] == [7, 3, 9, 1, 4]
    with pytest.raises(ValueError, match="5 tasks but 2 costs"):
        workers.run(tasks, [1.0, 2.0])


def test_a_helper_that_cannot_start_leaves_plans_to_run_alone() -> None:
    helpers = ObjectWorkers(1, preload=("service.no_such_module",))  # its import fails: it never says ready
    try:
        helpers.start()
        assert helpers.idle() == 0
        tasks = [partial(np.arange, n) for n in (3, 5)]
        assert [len(r) for r in helpers.run(tasks, [3, 5])] == [3, 5]
    finally:
        helpers.close()


def test_every_fingerprinted_plan_is_the_same_with_helpers(workers: ObjectWorkers) -> None:
    # Every case of the plan fingerprints (default, analytic, combined and no-model scorers on
    # several scenes): digests of the whole plan and of both transports' bytes.
    assert fingerprints(workers=workers) == fingerprints()


def test_targets_and_options_plan_the_same_with_helpers(workers: ObjectWorkers) -> None:
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(seed=0))
    camera = Transform.from_matrix(rendered.T_world_camera)
    models = load_models(default_selection())
    first = plan(rendered.points_world, PlanOptions(camera_pose=camera), models=models)
    cases = [
        PlanOptions(camera_pose=camera, target=Target(object_id=first.objects[2].id)),
        PlanOptions(sample=SampleParams(complete_hidden_sides=False), score=ScoreParams(scorer="analytic")),
        PlanOptions(camera_pose=camera, seed=11, sample=SampleParams(seeds_per_object=16)),
    ]
    for options in cases:
        alone = plan(rendered.points_world, options, models=models)
        shared = plan(rendered.points_world, options, models=models, workers=workers)
        assert len(alone.grasps) > 0
        np.testing.assert_array_equal(shared.grasps.array, alone.grasps.array)
        # everything else the plan says, as the REST answer writes it (timings aside)
        assert without_timings(plan_to_rest(shared)) == without_timings(plan_to_rest(alone))


def without_timings(answer: dict) -> dict:
    return {k: v for k, v in answer.items() if k != "timings_ms"}


def test_a_helper_that_dies_costs_no_plan() -> None:
    rendered = synthetic.render_point_cloud(synthetic.standard_scene(seed=0))
    options = PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera))
    alone = plan(rendered.points_world, options)
    others = {p.pid for p in multiprocessing.active_children()}  # e.g. the module's helpers
    helpers = ObjectWorkers(1)
    try:
        helpers.start()
        (helper,) = [p for p in multiprocessing.active_children() if p.pid not in others]
        assert helper.pid is not None
        os.kill(helper.pid, signal.SIGKILL)
        helper.join(30)
        after_death = plan(rendered.points_world, options, workers=helpers)  # its share runs here
        np.testing.assert_array_equal(after_death.grasps.array, alone.grasps.array)
        helpers.start()  # the new helper, started in the background
        assert helpers.idle() == 1
        again = plan(rendered.points_world, options, workers=helpers)  # on the new helper
        np.testing.assert_array_equal(again.grasps.array, alone.grasps.array)
        (new_helper,) = [p for p in multiprocessing.active_children() if p.pid not in others]
        assert new_helper.pid != helper.pid and new_helper.is_alive()
    finally:
        helpers.close()


def _children(pid: int) -> list[int]:
    tasks = Path(f"/proc/{pid}/task")
    return [int(c) for task in tasks.iterdir() for c in (task / "children").read_text().split()]


def test_a_server_with_helpers_plans_as_in_process(tmp_path) -> None:
    points = table_scene()
    expected = plan(points, PlanOptions(score=ScoreParams(scorer="analytic")), models=load_models(default_selection()))
    args = ["--plan-processes", "1", "--max-points", str(TEST_MAX_POINTS), "--log-level", "warning"]
    with LocalServer(tmp_path / "serve.log", extra_args=args, ready_timeout_s=READY_TIMEOUT_S) as server:
        assert server.process is not None
        assert len(_children(server.process.pid)) >= 1, "no helper process under the server"
        with GrpcClient(server.grpc_target) as grpc_client, RestClient(server.http_url) as rest_client:
            for answer in (
                grpc_client.plan(points, {"scorer": "analytic"}),
                rest_client.plan(points, {"scorer": "analytic"}),
            ):
                assert len(answer["grasps"]) == len(expected.grasps) > 0
                widths = [g["width"] for g in answer["grasps"]]
                np.testing.assert_allclose(widths, expected.grasps.widths, rtol=0, atol=1e-6)
