"""The grasp-proposal stage (``service.pipeline.grasp_proposal``): GraphGrasp's per-point scores
placing the sampler's seeds (``sample.proposal_weight``).

- the seed probabilities follow the scores by the weight, and the draw follows them;
- the network's points come from the card's crop, in the table frame;
- a real exported GraphGrasp graph (a small untrained network, its card given the crop a
  training run writes) in the real pipeline: off, the plan is the one without the model to the
  bit; on, the seeds move and the stage is timed; asked of a server without the model, or out
  of range, it is the request's error naming the field;
- the graph candidates: a pose given at a box's contact decodes to a grasp across the box, and
  the real graph's poses go through the sampler's checks in a plan;
- a card without the crop does not load as a proposal model;
- through a real ``graspd serve`` on REST and gRPC, the same plan on both.
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest
import torch
from loopback import READY_TIMEOUT_S, table_scene
from test_graphgrasp import SMALL  # the network tests' small config (N = 256)

from client.graspd_client import GrpcClient, PlanError, RestClient
from client.local_server import LocalServer
from models.graphgrasp.dataset import inplane_angles
from models.graphgrasp.export import export_graphgrasp
from models.graphgrasp.network import GraphGrasp, approach_views
from service.core.errors import InvalidArgument
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import Limits, PlanOptions, SampleParams, ScoreParams
from service.core.results import Plan
from service.core.transform import Transform
from service.pipeline.grasp_proposal import (
    GraspPoses,
    GraspProposal,
    ProposalCrop,
    check_model,
    pose_axes,
    propose,
    proposed_grasps,
)
from service.pipeline.objects import ObjectCloud
from service.pipeline.run import plan, segment_scene, validate_points
from service.pipeline.sampling import ReachLimit, draw_seeds, scene_obstacles
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR, LoadedModels, load_models
from service.runtime.onnx_model import CARD_FILE, ModelLoadError, OnnxModel

ANALYTIC = ScoreParams(scorer="analytic")
# the crop a training run writes (models.graphgrasp.train.serving_crop), about the table frame's origin
CROP = {"center_x": 0.0, "center_y": 0.0, "half_extent_xy": 0.15, "z_min": -0.03, "z_max": 0.35}


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    torch.manual_seed(0)
    directory = tmp_path_factory.mktemp("graphgrasp_proposal")
    export_graphgrasp(GraphGrasp(SMALL), directory, version="test")
    card = json.loads((directory / CARD_FILE).read_text())
    card["preprocessing"]["crop"] = CROP
    (directory / CARD_FILE).write_text(json.dumps(card))
    return directory


@pytest.fixture(scope="module")
def models(model_dir: Path) -> LoadedModels:
    return LoadedModels(grasp_proposal=OnnxModel(model_dir))


def test_seed_weights_follow_the_scores_by_the_weight() -> None:
    points = np.stack([np.linspace(0.0, 0.1, 40), np.zeros(40), np.full(40, 0.02)], axis=1)
    obj = ObjectCloud(0, points, np.tile([0.0, 0.0, 1.0], (40, 1)))
    scored = np.arange(40) < 10  # the network sees a grasp on the first quarter only
    proposal = GraspProposal(points.copy(), scored.astype(float))
    np.testing.assert_array_equal(proposal.point_scores(points), scored)
    assert (proposal.point_scores(points + [0.0, 0.0, 0.05]) == 0).all()  # beyond NEAR: no score
    uniform, half, only = (proposal.seed_weights([obj], w)[0] for w in (0.0, 0.5, 1.0))
    np.testing.assert_allclose(uniform, 1 / 40)
    np.testing.assert_allclose(half[scored], 0.5 / 40 + 0.5 / 10, rtol=1e-6)
    np.testing.assert_allclose(half[~scored], 0.5 / 40, rtol=1e-6)
    assert only[~scored].max() < 1e-9 and only.sum() == pytest.approx(1.0)
    seeds = draw_seeds(obj, SampleParams(seeds_per_object=8), np.random.default_rng(0), only)
    assert len(set(seeds)) == 8 and scored[seeds].all()
    # more seeds than scored points: the scored ones all, then the rest
    seeds = draw_seeds(obj, SampleParams(seeds_per_object=16), np.random.default_rng(0), only)
    assert len(set(seeds)) == 16 and scored[seeds].sum() == 10
    # an object the network gave nothing: uniform whatever the weight
    nothing = GraspProposal(points.copy(), np.zeros(40))
    np.testing.assert_allclose(nothing.seed_weights([obj], 1.0)[0], 1 / 40)


def test_the_network_points_come_from_the_cards_crop_in_the_table_frame(models: LoadedModels) -> None:
    model = models.grasp_proposal
    assert model is not None
    rng = np.random.default_rng(0)
    cloud = rng.uniform([-0.4, -0.4, -0.1], [0.4, 0.4, 0.5], (20_000, 3))
    T = Transform.from_matrix(np.array([[1, 0, 0, 0.1], [0, 1, 0, 0], [0, 0, 1, -0.2], [0, 0, 0, 1.0]]))
    cloud[0] = np.nan  # non-finite points are left out
    proposal = propose(model, cloud, T, rng)
    assert proposal.points.shape == (SMALL.num_points, 3) and proposal.scores.shape == (SMALL.num_points,)
    assert ProposalCrop.from_card(model.preprocessing, "card").inside(proposal.points).all()
    assert ((proposal.scores >= 0) & (proposal.scores <= 1)).all()
    few = propose(model, cloud[1:60], T, rng)  # fewer points in the crop than the network takes: drawn again
    assert len(few.points) == SMALL.num_points and len(np.unique(few.points, axis=0)) < SMALL.num_points
    assert len(propose(model, cloud[1:60] + [5.0, 0.0, 0.0], T, rng).points) == 0  # nothing in the crop


def test_a_card_without_the_crop_is_no_proposal_model(model_dir: Path, tmp_path: Path) -> None:
    for name in ("model.onnx",):
        (tmp_path / name).write_bytes((model_dir / name).read_bytes())
    card = json.loads((model_dir / CARD_FILE).read_text())
    del card["preprocessing"]["crop"]
    (tmp_path / CARD_FILE).write_text(json.dumps(card))
    with pytest.raises(ModelLoadError, match="no crop"):
        check_model(OnnxModel(tmp_path))


def _grasp_rows(result: Plan) -> np.ndarray:
    return np.concatenate([result.grasps.positions, result.grasps.widths[:, None], result.grasps.scores[:, None]], 1)


def test_off_it_changes_nothing_on_it_moves_the_seeds(models: LoadedModels) -> None:
    scene = table_scene()
    without = plan(scene, PlanOptions(score=ANALYTIC))
    off = plan(scene, PlanOptions(score=ANALYTIC), models=models)
    np.testing.assert_array_equal(_grasp_rows(off), _grasp_rows(without))
    assert "propose" not in off.timings_ms
    on = plan(scene, PlanOptions(score=ANALYTIC, sample=SampleParams(proposal_weight=1.0)), models=models)
    assert "propose" in on.timings_ms and len(on.grasps) > 0
    assert [o.id for o in on.objects] == [o.id for o in without.objects]  # segmentation untouched
    assert not np.array_equal(_grasp_rows(on), _grasp_rows(without))
    again = plan(scene, PlanOptions(score=ANALYTIC, sample=SampleParams(proposal_weight=1.0)), models=models)
    np.testing.assert_array_equal(_grasp_rows(again), _grasp_rows(on))  # deterministic for a seed

    # the proposal itself, as the plan makes it: the seeds' points score above the object's mean
    segmented = segment_scene(validate_points(scene, Limits()), PlanOptions())
    model = models.grasp_proposal
    assert model is not None
    proposal = propose(model, scene, segmented.T_table_cloud, np.random.default_rng([0, 1]))
    obj = segmented.objects[0]
    weights = proposal.seed_weights([obj], 1.0)[0]
    scores = proposal.point_scores(obj.points)
    if scores.sum() > 0:
        seeds = draw_seeds(obj, SampleParams(seeds_per_object=16), np.random.default_rng(0), weights)
        assert scores[seeds].mean() >= scores.mean()


def _one_hot(count: int, index: int) -> np.ndarray:
    row = np.zeros((1, count))
    row[0, index] = 1.0
    return row


def test_a_pose_at_a_contact_decodes_to_a_grasp_across_the_box() -> None:
    # table_scene's first box: 4 cm along the cloud's x, centred at x = 0.05, 8 cm tall. A pose
    # at its near face's contact (x = 0.03, 5 cm up), approaching from above, closing along x.
    segmented = segment_scene(validate_points(table_scene(), Limits()), PlanOptions())
    T = segmented.T_table_cloud
    contact = T.apply(np.array([[0.03, 0.0, 0.05]]))[0]
    closing = T.rotation.as_matrix() @ np.array([1.0, 0.0, 0.0])
    views = approach_views(300)
    down = int(np.argmax(views[:, 2]))  # the view nearest +z: approach nearest straight down
    angle_bin = int(inplane_angles(-views[down][None], closing[None])[0] / np.pi * 12)
    poses = GraspPoses(
        points=contact[None],
        view_probabilities=_one_hot(300, down),
        angle_probabilities=_one_hot(12, angle_bin),
        depth_probabilities=_one_hot(4, 1),
        width=np.array([0.046]),  # the box's 4 cm and the 6 mm margin
        views=views,
        depths=np.array([0.01, 0.02, 0.03, 0.04]),
    )
    axes = pose_axes(poses, views=1, angles=1)
    np.testing.assert_allclose(np.einsum("ij,ij->i", axes["approach"], axes["closing"]), 0.0, atol=1e-12)
    assert abs(float(axes["closing"][0] @ closing)) > np.cos(np.radians(15 + 1))  # within the bin and the view
    assert axes["depth"][0] == 0.02 and axes["width"][0] == 0.046

    params = SampleParams()
    obstacles, labels = scene_obstacles(segmented.object_points, segmented.labels, segmented.objects, segmented.objects)
    proposal = GraspProposal(np.zeros((0, 3)), np.zeros(0), poses)
    reach = ReachLimit.from_params(params, T)
    sampled = proposed_grasps(proposal, segmented.objects, obstacles, labels, BAXTER_ELECTRIC, params, reach)
    grasps = sampled.grasps
    box = next(o.id for o in segmented.objects if np.linalg.norm(o.points - contact, axis=1).min() < 0.01)
    assert len(grasps) > 0 and (grasps.object_ids == box).all()
    centre_cloud = T.inverse().apply(grasps.positions)
    aligned = np.abs(grasps.rotation_matrices[:, :, 1] @ closing) > np.cos(np.radians(16))
    assert aligned.any()
    # centred on the box across its 4 cm (the jaw check centres the jaws on what lies between them)
    assert np.abs(centre_cloud[aligned, 0] - 0.05).max() < 0.01
    assert (grasps.widths[aligned] >= 0.04).all() and (grasps.widths[aligned] <= BAXTER_ELECTRIC.max_width).all()
    # the other object gets nothing: no node near it
    only = proposed_grasps(proposal, segmented.objects, obstacles, labels, BAXTER_ELECTRIC, params, reach, {box + 1})
    assert len(only.grasps) == 0


def test_the_graph_candidates_in_a_plan(models: LoadedModels) -> None:
    graph = PlanOptions(score=ANALYTIC, sample=SampleParams(candidates="graph"))
    result = plan(table_scene(), graph, models=models)
    assert "propose" in result.timings_ms and result.versions["grasp_proposal"] == "graphgrasp/test"
    # at most the frames of every grasp node: views x angles x both sides
    assert result.counts["candidates"] <= SMALL.grasp_nodes * 2 * 2 * 2
    assert set(result.grasps.object_ids.tolist()) <= {o.id for o in result.objects}
    again = plan(table_scene(), graph, models=models)
    np.testing.assert_array_equal(_grasp_rows(again), _grasp_rows(result))
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), graph)
    assert error.value.field == "sample.candidates" and "grasp-proposal model" in error.value.message
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(sample=SampleParams(candidates="oracle")), models=models)
    assert error.value.field == "sample.candidates" and "antipodal" in error.value.message


def test_the_shipped_model_loads_and_serves_both_ways() -> None:
    shipped = REPO_MODELS_DIR / MODEL_SLOTS["grasp_proposal"].default
    model = load_models({"grasp_proposal": str(shipped)}).grasp_proposal
    assert model is not None and model.name == "graphgrasp" and model.card["task"] == "grasp_proposal"
    crop = check_model(model)
    assert crop.half_extent_xy == 0.15 and int(model.preprocessing["num_points"]) == model.input_shapes["points"][1]
    card = model.card
    assert card["parameters"] < card["paper_parameters"] and set(card["latency_ms"]) == {"1024", "15000"}
    assert card["metrics"]["held_out_families"] == ["blob"] and not card["parity"]["held_out_scenes"]["failures"]
    models = LoadedModels(grasp_proposal=model)
    seeded = plan(table_scene(), PlanOptions(score=ANALYTIC, sample=SampleParams(proposal_weight=0.7)), models=models)
    graph = plan(table_scene(), PlanOptions(score=ANALYTIC, sample=SampleParams(candidates="graph")), models=models)
    for result in (seeded, graph):
        assert result.versions["grasp_proposal"] == "graphgrasp/v1" and "propose" in result.timings_ms
    assert len(seeded.grasps) > 0  # the uniform share alone finds the boxes' grasps


def test_without_the_model_or_out_of_range_it_is_the_requests_error(models: LoadedModels) -> None:
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(sample=SampleParams(proposal_weight=0.5)))
    assert error.value.field == "sample.proposal_weight" and "grasp-proposal model" in error.value.message
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(sample=replace(SampleParams(), proposal_weight=1.5)), models=models)
    assert error.value.field == "sample.proposal_weight"


# Both transports ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def proposal_server(model_dir: Path, tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    log = tmp_path_factory.mktemp("proposal_server") / "serve.log"
    args = ["--grasp-quality-model", "none", "--proposal-model", str(model_dir), "--log-level", "warning"]
    with LocalServer(log, extra_args=args, ready_timeout_s=READY_TIMEOUT_S) as running:
        yield running


def test_the_proposal_on_both_transports(proposal_server: LocalServer, models: LoadedModels) -> None:
    server = proposal_server
    options = {"scorer": "analytic", "sampling": {"proposal_weight": 0.7}}
    expected = plan(table_scene(), PlanOptions(score=ANALYTIC, sample=SampleParams(proposal_weight=0.7)), models=models)
    with RestClient(server.http_url, timeout=60.0) as rest, GrpcClient(server.grpc_target, timeout=60.0) as grpc_:
        responses = [client.plan(table_scene(), options) for client in (rest, grpc_)]
        for response in responses:
            assert "propose" in response["timings_ms"] and response["versions"]["grasp_proposal"] == "graphgrasp/test"
            assert [g["score"] for g in response["grasps"]] == pytest.approx(expected.grasps.scores.tolist())
        graph = plan(table_scene(), PlanOptions(score=ANALYTIC, sample=SampleParams(candidates="graph")), models=models)
        for client in (rest, grpc_):
            response = client.plan(table_scene(), {"scorer": "analytic", "sampling": {"candidates": "graph"}})
            assert [g["score"] for g in response["grasps"]] == pytest.approx(graph.grasps.scores.tolist())
            assert response["counts"]["candidates"] == graph.counts["candidates"]
        for client in (rest, grpc_):  # out of range: the field and its limit
            with pytest.raises(PlanError) as error:
                client.plan(table_scene(), {"sampling": {"proposal_weight": 2.0}})
            assert error.value.code == "INVALID_ARGUMENT" and "proposal_weight" in error.value.message
        assert rest.ready()
