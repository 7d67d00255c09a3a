"""The closing-region crop (service.pipeline.learned_quality) on hand-built geometry with known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from client.graspd_client import PlanError
from service.core.grasp import GraspBatch
from service.core.gripper import BAXTER_ELECTRIC as GRIPPER
from service.core.params import PlanOptions, SampleParams, ScoreParams
from service.core.transform import Transform
from service.pipeline.learned_quality import CROP, CropParams, closing_region_points, expected_quality, input_name
from service.pipeline.run import plan
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR, LoadedModels
from service.runtime.onnx_model import OnnxModel
from service.scenes import synthetic

SCALE = CROP.scale


def batch(
    positions: np.ndarray, rotations: np.ndarray, widths: np.ndarray, object_ids: np.ndarray | None = None
) -> GraspBatch:
    n = len(positions)
    return GraspBatch.from_parts(
        positions=positions,
        rotations=rotations,
        widths=widths,
        depths=np.full(n, 0.02),
        object_ids=np.zeros(n) if object_ids is None else object_ids,
        contacts=np.zeros((n, 2, 3)),
    )


def lattice(lower: tuple[float, float, float], upper: tuple[float, float, float], step: float) -> np.ndarray:
    axes = [np.arange(lo, hi + 1e-12, step) for lo, hi in zip(lower, upper)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, 3)


# A solid lattice of points in the grasp frame, 6 mm apart, offset by 0.5 mm so no
# point lies on a face of the region (x in [-0.037, 0], |y| <= w/2, |z| <= 0.021).
LOCAL = lattice((-0.0515, -0.0355, -0.0315), (0.0125, 0.0365, 0.0325), 0.006)
WIDTH = 0.032


def expected_inside(local: np.ndarray, width: float) -> np.ndarray:
    return (
        (local[:, 0] >= -GRIPPER.pad_length)
        & (local[:, 0] <= 0)
        & (np.abs(local[:, 1]) <= width / 2)
        & (np.abs(local[:, 2]) <= GRIPPER.finger_breadth / 2)
    )


@pytest.fixture(scope="module")
def pose() -> tuple[np.ndarray, np.ndarray]:
    rotation = Rotation.from_euler("xyz", [0.4, -1.1, 2.0]).as_matrix()
    return rotation, np.array([0.61, -0.12, 0.07])


def test_box_between_the_jaws_count_and_frame(pose) -> None:
    rotation, origin = pose
    scene = LOCAL @ rotation.T + origin  # the lattice placed at the grasp, table frame
    inside = expected_inside(LOCAL, WIDTH)
    assert 0 < inside.sum() <= 256 and (~inside).sum() > 0  # both sides exercised, no thinning
    crops, counts = closing_region_points(scene, batch(origin[None], rotation[None], np.array([WIDTH])), GRIPPER)
    assert crops.shape == (1, CROP.num_points, 3) and crops.dtype == np.float32
    assert counts.tolist() == [int(inside.sum())]
    # The crop holds exactly the inside points, in the grasp frame, divided by the scale.
    got = np.unique(np.round(crops[0].astype(np.float64) * SCALE, 6), axis=0)
    want = np.unique(np.round(LOCAL[inside], 6), axis=0)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # Fingertips at x = 0, pads back to -pad_length; the points fill |y| <= w/2.
    assert crops[0, :, 0].max() * SCALE <= 0 and crops[0, :, 0].min() * SCALE >= -GRIPPER.pad_length
    assert np.abs(crops[0, :, 1]).max() * SCALE <= WIDTH / 2


def test_a_single_point_lands_where_the_frame_says(pose) -> None:
    rotation, origin = pose
    local = np.array([-0.01, 0.005, -0.003])  # 1 cm behind the tips, towards finger 2, below
    crops, counts = closing_region_points(
        (rotation @ local + origin)[None], batch(origin[None], rotation[None], np.array([WIDTH])), GRIPPER
    )
    assert counts.tolist() == [1]
    np.testing.assert_allclose(crops[0], np.tile(local / SCALE, (CROP.num_points, 1)), atol=1e-5)


def test_jaw_swap_symmetry(pose) -> None:
    """Turning the grasp by pi about its approach swaps the jaws: y, z change sign, x stays."""
    rotation, origin = pose
    scene = LOCAL @ rotation.T + origin
    flipped = rotation @ np.diag([1.0, -1.0, -1.0])
    crops, counts = closing_region_points(
        scene, batch(np.stack([origin, origin]), np.stack([rotation, flipped]), np.full(2, WIDTH)), GRIPPER
    )
    assert counts[0] == counts[1]
    mirrored = crops[1] * np.array([1.0, -1.0, -1.0], dtype=np.float32)
    np.testing.assert_allclose(
        np.unique(np.round(crops[0], 4), axis=0), np.unique(np.round(mirrored, 4), axis=0), atol=2e-4
    )


def test_thinning_empty_grasps_and_determinism(pose) -> None:
    rotation, origin = pose
    dense = lattice(
        (-0.0404, -0.0304, -0.0254), (0.005, 0.03, 0.025), 0.0015
    )  # ~33k points, ~23k inside, none on a face
    scene = dense @ rotation.T + origin
    far = origin + np.array([1.0, 1.0, 1.0])  # nothing there
    rng = np.random.default_rng(3)
    many = np.repeat(origin[None], 40, axis=0) + rng.normal(0, 0.004, (40, 3))
    positions = np.vstack([origin, far, many])
    rotations = np.concatenate([np.stack([rotation, rotation]), Rotation.random(40, random_state=1).as_matrix()])
    grasps = batch(positions, rotations, np.full(42, 0.05), object_ids=np.arange(42) % 3)
    crops, counts = closing_region_points(scene, grasps, GRIPPER)
    assert counts[0] > CROP.num_points  # thinned: 256 distinct points spread over the region
    assert len(np.unique(crops[0], axis=0)) == CROP.num_points
    assert crops[0, :, 0].min() * SCALE < -0.03 and crops[0, :, 0].max() * SCALE > -0.005
    assert counts[1] == 0 and not crops[1].any()
    again, again_counts = closing_region_points(scene, grasps, GRIPPER)
    np.testing.assert_array_equal(crops, again)
    # A grasp's crop does not depend on what else is in the batch (up to float32
    # rounding: the GEMM blocks differ).
    alone, alone_counts = closing_region_points(scene, grasps[np.array([5, 0])], GRIPPER)
    np.testing.assert_array_equal(alone_counts, counts[[5, 0]])
    np.testing.assert_allclose(alone, crops[[5, 0]], atol=1e-5)


def test_preprocessing_round_trip_and_expected_quality() -> None:
    card = CROP.preprocessing()
    assert CropParams.from_preprocessing(card) == CROP
    with pytest.raises(ValueError, match="preprocessing.crop"):
        CropParams.from_preprocessing({"crop": "whole_object"})
    probabilities = np.array([[1, 0, 0, 0, 0], [0, 0, 0, 0, 1], [0.2] * 5])
    np.testing.assert_allclose(expected_quality(probabilities), [0.0, 1.0, 0.5])


# --------------------------------------------------------------------------- the shipped model

SHIPPED = REPO_MODELS_DIR / "pointnet_grasp" / "v1"


@pytest.fixture(scope="module")
def shipped_model():
    return OnnxModel(SHIPPED)


@pytest.fixture(scope="module")
def standard_view():
    scene = synthetic.standard_scene(0)
    rendered = synthetic.render_point_cloud(scene)
    return rendered.points_world, rendered.T_world_camera


def test_shipped_card_matches_the_crop(shipped_model) -> None:
    """Training and serving see the same input: the card's preprocessing is the crop's."""
    assert shipped_model.card["task"] == "grasp_quality"
    assert shipped_model.input_shapes[input_name(shipped_model)] == [-1, CROP.num_points, 3]
    assert CropParams.from_preprocessing(shipped_model.preprocessing) == CROP


def test_every_scorer_in_process_with_the_shipped_model(shipped_model, standard_view) -> None:
    points, T_world_camera = standard_view
    models = LoadedModels(grasp_quality=shipped_model)
    # A third of the default seeds (~350 candidates): the network costs ~1 ms a grasp.
    base = PlanOptions(camera_pose=Transform.from_matrix(T_world_camera), sample=SampleParams(seeds_per_object=16))
    plans = {}
    for scorer in ("analytic", "learned", "combined"):
        plans[scorer] = plan(points, dataclasses.replace(base, score=ScoreParams(scorer=scorer)), models=models)
    for scorer, result in plans.items():
        g = result.grasps
        assert len(g) > 0, scorer
        assert (np.diff(g.scores) <= 1e-12).all(), scorer  # ranked best first
    assert plan(points, base, models=models).versions["scorer"] == "analytic"  # the default, model loaded or not
    assert plans["combined"].versions["grasp_quality"] == f"{shipped_model.name}/{shipped_model.version}"

    # analytic: today's plan, bit for bit, and no learned columns or timings.
    baseline = plan(points, base)
    np.testing.assert_array_equal(plans["analytic"].grasps.array, baseline.grasps.array)
    assert not plans["analytic"].grasps.learned_classes.any() and "score.inference" not in plans["analytic"].timings_ms

    weights = np.asarray(ScoreParams().weights)
    for scorer in ("learned", "combined"):
        g, timings = plans[scorer].grasps, plans[scorer].timings_ms
        p = g.class_probabilities
        np.testing.assert_allclose(p.sum(axis=1), 1.0, atol=1e-5)
        np.testing.assert_array_equal(g.learned_classes, p.argmax(axis=1) + 1)
        assert timings["score.crop"] > 0 and timings["score.inference"] > 0
        assert timings["score.crop"] + timings["score.inference"] <= timings["score"]
    learned, combined = plans["learned"].grasps, plans["combined"].grasps
    np.testing.assert_allclose(learned.scores, expected_quality(learned.class_probabilities), atol=1e-12)
    assert (learned.learned_classes > 0).all()  # every returned grasp was scored by the network
    metrics = combined.metrics.copy()
    metrics[:, 0] = expected_quality(combined.class_probabilities)
    np.testing.assert_allclose(combined.scores, metrics @ weights / weights.sum(), atol=1e-12)
    assert (combined.quality_classes > 0).all()  # combined keeps the analytic rejection


def test_scorers_through_the_real_server(server, rest_client, grpc_client, scene_points) -> None:
    """The conftest server loads the shipped model: every scorer answers on both transports."""
    for scorer in ("analytic", "learned", "combined", "success"):
        rest = rest_client.plan(scene_points, {"scorer": scorer, "seed": 1})
        grpc_response = grpc_client.plan(scene_points, {"scorer": scorer, "seed": 1})
        for response in (rest, grpc_response):
            assert response["versions"]["scorer"] == scorer
            assert response["grasps"], scorer
            for grasp in response["grasps"]:
                if scorer in ("analytic", "success"):  # the network ran on none of these
                    assert grasp["learned_class"] == 0 and grasp["class_probabilities"] == []
                else:
                    assert 1 <= grasp["learned_class"] <= 5
                    assert abs(sum(grasp["class_probabilities"]) - 1.0) < 1e-4
        assert [g["score"] for g in rest["grasps"]] == pytest.approx(
            [g["score"] for g in grpc_response["grasps"]], abs=1e-5
        )
    default = rest_client.plan(scene_points, {"seed": 1})  # the server loads the executed-success model
    assert default["versions"]["scorer"] == "success"
    assert default["versions"]["success_model"] == MODEL_SLOTS["success_model"].default
    assert "grasp_quality" in default["versions"]
    for client in (rest_client, grpc_client):
        with pytest.raises(PlanError) as error:
            client.plan(scene_points, {"scorer": "neural"})
        assert error.value.code == "INVALID_ARGUMENT" and "options.scorer" in error.value.message
