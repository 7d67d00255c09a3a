"""The executed-success model and the "success" scorer.

- ``features_from`` reads the pose against the table as its docstring says, and
  the service's ``grasp_features`` on a plan's grasps gives the same numbers;
- ``models.success_mlp.train`` trains on a synthetic trials file, exports a model
  the server's loader takes, whose onnxruntime output matches torch, and which
  has learnt what the synthetic labels depend on;
- the shipped success model's (the slot's default) card metrics and threshold, and its parity on
  features built from a real plan;
- the scorer in the pipeline: it ranks by p_success, declines below the card's
  default, and is the request's error on a server without the model; end to end
  over REST and gRPC against a real ``graspd serve``.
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

from client.graspd_client import GrpcClient, PlanError, RestClient, pose_from_transform
from client.local_server import LocalServer
from models.success_mlp import train as success_train
from models.success_mlp.network import Probability, SuccessMLP
from service.core.errors import InvalidArgument
from service.core.grasp import GraspBatch
from service.core.gripper import BAXTER_ELECTRIC
from service.core.params import DeclineParams, Limits, PlanOptions, ScoreParams, SegmentParams
from service.core.results import Plan
from service.core.transform import Transform
from service.pipeline.objects import ObjectCloud
from service.pipeline.run import plan, sample_scene, segment_scene, validate_points
from service.pipeline.success_features import (
    BEYOND_FINGERTIPS,
    CONTACT_BAND,
    FEATURE_NAMES,
    features_from,
    fingertip_tapers,
    grasp_features,
    height_map_solid,
    object_solids,
    pad_fills,
    predict_success,
    reads_bodies,
    reads_pad_fills,
)
from service.runtime.model_slots import MODEL_SLOTS, REPO_MODELS_DIR, LoadedModels, load_models
from service.runtime.onnx_model import OnnxModel
from service.scenes import synthetic

SUCCESS = ScoreParams(scorer="success")


def test_features_read_the_pose_against_the_table() -> None:
    # approach straight down (x = -z), closing along the table's y, 4 cm open, 3 cm up on a 5 cm object
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # columns: approach, closing, z
    side = np.eye(3)  # approach along x: horizontal
    metrics = np.tile(np.linspace(0.1, 0.5, 5), (2, 1))
    positions, widths, tops = np.array([[0, 0, 0.03], [0, 0, 0.02]]), np.array([0.04, 0.05]), np.array([0.05, 0.05])
    volumes = np.array([0.1, 0.25])
    # both close along y: the first object's centroid 3 cm along x from the grasp (across the
    # closing), the second's 2 cm along x and 1 cm along the closing axis, which turns nothing
    centroids = np.array([[0.03, 0.0, 0.02], [0.02, 0.01, 0.01]])
    rotations = np.stack([down, side])
    f = features_from(
        metrics,
        rotations,
        positions,
        widths,
        tops,
        0.08,
        np.zeros((2, 2)),
        volumes,
        centroids,
        pad_fills=np.zeros((2, 2)),
        object_bottoms=np.array([0.0, 0.015]),  # the second rests on something 1.5 cm tall
    )
    named = [dict(zip(FEATURE_NAMES, row, strict=True)) for row in f.astype(float)]
    assert f.shape == (2, len(FEATURE_NAMES)) and f.dtype == np.float32
    assert named[0]["approach_down"] == pytest.approx(1.0) and named[1]["approach_down"] == pytest.approx(0.0)
    assert named[0]["closing_tilt"] == pytest.approx(0.0) and named[0]["width_ratio"] == pytest.approx(0.5)
    assert named[0]["below_top"] == pytest.approx(0.02) and named[1]["below_top"] == pytest.approx(0.03)
    assert named[0]["force_closure"] == pytest.approx(0.1) and named[0]["collision_margin"] == pytest.approx(0.5)
    assert named[1]["object_volume"] == pytest.approx(0.25)
    assert named[0]["above_bottom"] == pytest.approx(0.03) and named[1]["above_bottom"] == pytest.approx(0.005)
    # The weight turns the object about the closing axis by its offset across it.
    assert named[0]["gravity_lever"] == pytest.approx(0.03, rel=1e-5)
    assert named[1]["gravity_lever"] == pytest.approx(0.02, rel=1e-5)
    assert named[0]["gravity_torque"] == pytest.approx(0.003, rel=1e-5)
    assert named[1]["gravity_torque"] == pytest.approx(0.005, rel=1e-5)


def test_the_volume_under_a_box_and_a_dome_as_a_camera_above_sees_them() -> None:
    # A 4 x 6 x 5 cm box: its top face seen, its sides as completion infers them (walls of points).
    x, y = np.meshgrid(np.arange(0.0, 0.04, 0.002), np.arange(0.0, 0.06, 0.002))
    top = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.05)])
    z = np.arange(0.0, 0.05, 0.002)
    walls = [np.column_stack([np.full(z.size, 0.0), np.full(z.size, 0.03), z])]
    box = np.concatenate([top, *walls])
    # cells of 5 mm over the face's 4 x 6 cm, each 5 cm tall (the edge cells partly covered count whole)
    assert height_map_solid(box)[0] == pytest.approx(0.04 * 0.06 * 0.05 * 1000, rel=0.25)
    # A hemisphere of radius 3 cm seen from above: its volume, 2/3 pi r^3, less the excess of each
    # cell's highest point over its mean on the slope (about a fifth here, 5 mm cells on a 6 cm dome)
    r = 0.03
    gx, gy = np.meshgrid(np.linspace(-r, r, 61), np.linspace(-r, r, 61))
    inside = gx**2 + gy**2 <= r**2
    dome = np.column_stack([gx[inside], gy[inside], np.sqrt(r**2 - gx[inside] ** 2 - gy[inside] ** 2)])
    assert 1.0 <= height_map_solid(dome)[0] / (2 / 3 * np.pi * r**3 * 1000) <= 1.25
    assert height_map_solid(np.zeros((0, 3)))[0] == 0.0
    # The solids' centroids: the box's middle, the dome's axis at 3/8 r (the columns' heights
    # weigh it, so the slope's cells that count whole lift it a little).
    _, box_centroid = height_map_solid(box)
    assert box_centroid == pytest.approx([0.02, 0.03, 0.025], abs=0.003)
    _, dome_centroid = height_map_solid(dome)
    assert dome_centroid[:2] == pytest.approx([0.0, 0.0], abs=0.002)
    assert dome_centroid[2] == pytest.approx(3 / 8 * r, abs=0.003)


def test_a_grasp_off_a_long_objects_middle_reads_its_weights_lever() -> None:
    # A 20 x 2 x 2 cm bar along x, its right end heavier (taller): grasps across it (closing
    # along y, from above) at its middle and near its left end.
    x, y = np.meshgrid(np.arange(0.0, 0.2, 0.002), np.arange(-0.01, 0.01, 0.002))
    z = np.where(x > 0.1, 0.04, 0.02)
    bar = np.column_stack([x.ravel(), y.ravel(), z.ravel()])
    volume, centroid = height_map_solid(bar)
    assert centroid[0] > 0.11  # pulled towards the taller end
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    positions = np.array([[centroid[0], 0.0, 0.01], [0.01, 0.0, 0.01]])
    f = features_from(
        np.zeros((2, 5)),
        np.stack([down, down]),
        positions,
        np.full(2, 0.02),
        np.full(2, 0.04),
        0.05,
        np.zeros((2, 2)),
        np.full(2, volume),
        np.tile(centroid, (2, 1)),
        pad_fills=np.zeros((2, 2)),
        object_bottoms=np.zeros(2),
    )
    lever = f[:, FEATURE_NAMES.index("gravity_lever")]
    assert lever[0] == pytest.approx(0.0, abs=1e-6) and lever[1] == pytest.approx(centroid[0] - 0.01, abs=1e-6)


def test_a_grasp_on_one_piece_of_a_body_reads_the_whole_bodys_weight() -> None:
    """A hammer in two segments, a handle and a head (taller, so heavier): a grasp on the
    handle reads the handle's own small solid centred under it without ``bodies``, and the
    two pieces' solid together, centred towards the head, with them."""
    x, y = np.meshgrid(np.arange(0.0, 0.1, 0.002), np.arange(-0.01, 0.01, 0.002))
    handle = np.column_stack([x.ravel(), y.ravel(), np.full(x.size, 0.02)])
    head = handle + [0.1, 0.0, 0.04]
    objects = [ObjectCloud(0, handle, np.zeros_like(handle)), ObjectCloud(1, head, np.zeros_like(head))]
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    batch = GraspBatch.from_parts(
        positions=np.array([[0.05, 0.0, 0.01]]),
        rotations=down[None],
        widths=np.array([0.03]),
        depths=np.array([0.02]),
        object_ids=np.array([0]),
        contacts=np.zeros((1, 6)),
    )
    alone_volume, alone_centroid = object_solids(batch, objects)
    one_body = np.array([0, 0])
    volume, centroid = object_solids(batch, objects, one_body)
    both = height_map_solid(np.concatenate([handle, head]))
    assert alone_volume[0] == pytest.approx(height_map_solid(handle)[0])
    assert alone_centroid[0, 0] == pytest.approx(0.05, abs=0.003)
    assert volume[0] == pytest.approx(both[0]) and centroid[0] == pytest.approx(both[1])
    assert centroid[0, 0] > 0.1  # the head pulls the centroid past the handle's end
    # each piece its own body: the pieces' own solids, as without bodies
    apart = object_solids(batch, objects, np.array([0, 1]))
    assert np.array_equal(apart[0], alone_volume) and np.array_equal(apart[1], alone_centroid)
    # the features: the piece's own lever and torque as before, the body's beside them
    features = dict(
        zip(FEATURE_NAMES, grasp_features(batch, objects, BAXTER_ELECTRIC, bodies=one_body)[0], strict=True)
    )
    assert features["gravity_lever"] == pytest.approx(abs(alone_centroid[0, 0] - 0.05), abs=1e-5)
    assert features["body_volume"] == pytest.approx(volume[0], rel=1e-5)
    assert features["body_lever"] == pytest.approx(centroid[0, 0] - 0.05, abs=1e-5)
    assert features["body_torque"] == pytest.approx((centroid[0, 0] - 0.05) * volume[0], rel=1e-4)
    alone = grasp_features(batch, objects, BAXTER_ELECTRIC)[0]
    for name in ("volume", "lever", "torque"):  # no bodies: each object its own
        gravity = {"volume": "object_volume", "lever": "gravity_lever", "torque": "gravity_torque"}[name]
        assert alone[FEATURE_NAMES.index(f"body_{name}")] == alone[FEATURE_NAMES.index(gravity)]


def _cloud(object_id: int, half_width_at: object, depth: float = 0.05) -> ObjectCloud:
    """A slab's two faces across y, their half-width a function of the height z (m)."""
    z = np.linspace(0.0, depth, 60)
    x = np.linspace(-0.02, 0.02, 9)
    zz, xx = np.meshgrid(z, x)
    half = half_width_at(zz)  # type: ignore[operator]
    points = np.concatenate([np.stack([xx, s * half, zz], axis=-1).reshape(-1, 3) for s in (-1.0, 1.0)])
    return ObjectCloud(object_id, points, np.zeros_like(points))


def test_the_tapers_see_an_object_widen_towards_the_fingertips_and_past_them() -> None:
    # Straight down onto three 5 cm tall slabs, fingertips 1 cm above the table: a straight-sided
    # one, one that widens downwards (towards the tips and past them) and one that narrows.
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])  # columns: approach, closing, z
    shapes = {1: lambda z: 0.02 + 0 * z, 2: lambda z: 0.025 - 0.2 * (z - 0.01), 3: lambda z: 0.015 + 0.2 * (z - 0.01)}
    objects = [_cloud(i, f) for i, f in shapes.items()]
    batch = GraspBatch.from_parts(
        positions=np.array([[0.0, 0.0, 0.01]] * 3),
        rotations=np.stack([down] * 3),
        widths=np.full(3, 0.05),
        depths=np.full(3, 0.02),
        object_ids=np.array([1, 2, 3]),
        contacts=np.zeros((3, 6)),
    )
    tapers = fingertip_tapers(batch, objects, BAXTER_ELECTRIC)
    assert tapers.shape == (3, 2)
    assert np.allclose(tapers[0], 0.0, atol=1e-9)  # the same width all the way
    # Widening downwards: 2 x 0.2 m/m over the pads' half-length between the halves' extents.
    half = BAXTER_ELECTRIC.pad_length / 2
    assert tapers[1, 0] > 0.0 and tapers[1, 0] == pytest.approx(2 * 0.2 * half, rel=0.15)
    assert tapers[1, 1] > 0.0 and tapers[2, 0] < 0.0 and tapers[2, 1] < 0.0
    # The features are the tapers over the max opening.
    features = features_from(
        batch.metrics,
        batch.rotation_matrices,
        batch.positions,
        batch.widths,
        np.full(3, 0.05),
        0.05,
        tapers,
        np.ones(3),
        batch.positions,
        pad_fills=np.full((3, 2), 0.5),
        object_bottoms=np.zeros(3),
    )
    assert np.allclose(features[:, FEATURE_NAMES.index("taper_pad")], tapers[:, 0] / 0.05, atol=1e-6)
    assert np.allclose(features[:, FEATURE_NAMES.index("taper_beyond")], tapers[:, 1] / 0.05, atol=1e-6)
    assert np.allclose(features[:, FEATURE_NAMES.index("pad_depth_fill")], 0.5)


def test_the_pad_fills_see_a_broad_face_fill_the_pads_and_a_thin_edge_not() -> None:
    # Straight down, fingertips 2 mm above the table: across a 5 cm tall slab 4 cm broad, and
    # across a plate lying flat, 8 mm thick; a grasp opened wider than the slab touches nothing.
    down = np.array([[0.0, 0.0, 1.0], [0.0, 1.0, 0.0], [-1.0, 0.0, 0.0]])
    slab, plate = _cloud(1, lambda z: 0.02 + 0 * z), _cloud(2, lambda z: 0.02 + 0 * z, depth=0.008)
    batch = GraspBatch.from_parts(
        positions=np.array([[0.0, 0.0, 0.002]] * 3),
        rotations=np.stack([down] * 3),
        widths=np.array([0.046, 0.046, 0.057]),
        depths=np.full(3, 0.02),
        object_ids=np.array([1, 2, 1]),
        contacts=np.zeros((3, 6)),
    )
    slab_wide = ObjectCloud(1, slab.points * np.array([1.0, 0.75, 1.0]), slab.normals)  # 3 cm across
    fills = pad_fills(batch, [slab, plate], BAXTER_ELECTRIC)
    pad, breadth = BAXTER_ELECTRIC.pad_length, BAXTER_ELECTRIC.finger_breadth
    # the slab fills the whole pad length (it is taller; its rows are 0.85 mm apart) and its 4 cm
    # of the 4.2 cm breadth; the plate only its 6 mm above the fingertips
    assert fills[0, 0] == pytest.approx(1.0, abs=0.002 / pad) and fills[0, 1] == pytest.approx(0.04 / breadth)
    assert fills[1, 0] == pytest.approx((0.008 - 0.002) / pad, abs=0.001 / pad)
    assert fills[1, 1] == pytest.approx(0.04 / breadth)
    fills = pad_fills(batch[np.array([2])], [slab_wide], BAXTER_ELECTRIC)
    assert np.allclose(fills, 0.0)  # its faces are 13 mm inside the pads: nothing near them
    # left out for a model that does not read them: not a number, so no model reads a made-up one
    features = grasp_features(batch, [slab, plate], BAXTER_ELECTRIC, with_pad_fills=False)
    columns = [FEATURE_NAMES.index(n) for n in ("pad_depth_fill", "pad_breadth_fill")]
    assert np.isnan(features[:, columns]).all() and np.isfinite(np.delete(features, columns, axis=1)).all()
    assert np.allclose(pad_fills(batch, [slab, plate], BAXTER_ELECTRIC), _fills_by_numpy(batch, [slab, plate]))


def _tapers_by_numpy(batch: GraspBatch, objects: list[ObjectCloud], gripper=BAXTER_ELECTRIC) -> np.ndarray:
    """``fingertip_tapers`` as whole-array numpy: every point in every grasp's frame at once."""

    def extent(y: np.ndarray, inside: np.ndarray) -> np.ndarray:
        top, bottom = np.where(inside, y, -np.inf).max(axis=1), np.where(inside, y, np.inf).min(axis=1)
        return np.where(inside.any(axis=1), top - bottom, 0.0)

    tapers = np.zeros((len(batch), 2))
    pad = gripper.pad_length
    for obj in objects:
        rows = np.flatnonzero(batch.object_ids == obj.id)
        local = np.einsum(
            "gpk,gkj->gpj", obj.points[None] - batch.positions[rows][:, None], batch.rotation_matrices[rows]
        )
        x, y = local[..., 0], local[..., 1]
        slab = (np.abs(local[..., 2]) <= gripper.finger_breadth / 2) & (np.abs(y) <= gripper.max_width / 2)
        inner, outer = slab & (x >= -pad) & (x < -pad / 2), slab & (x >= -pad / 2) & (x <= 0.0)
        past = slab & (x > 0.0) & (x <= BEYOND_FINGERTIPS)
        tapers[rows, 0] = extent(y, outer) - extent(y, inner)
        tapers[rows, 1] = extent(y, past) - extent(y, inner | outer)
    return tapers


def _fills_by_numpy(batch: GraspBatch, objects: list[ObjectCloud], gripper=BAXTER_ELECTRIC) -> np.ndarray:
    """``pad_fills`` as whole-array numpy."""

    def extent(v: np.ndarray, inside: np.ndarray) -> np.ndarray:
        top, bottom = np.where(inside, v, -np.inf).max(axis=1), np.where(inside, v, np.inf).min(axis=1)
        return np.where(inside.any(axis=1), top - bottom, 0.0)

    fills = np.zeros((len(batch), 2))
    pad, band = gripper.pad_length, CONTACT_BAND
    for obj in objects:
        rows = np.flatnonzero(batch.object_ids == obj.id)
        local = np.einsum(
            "gpk,gkj->gpj", obj.points[None] - batch.positions[rows][:, None], batch.rotation_matrices[rows]
        )
        x, y, z = local[..., 0], local[..., 1], local[..., 2]
        half_w = batch.widths[rows][:, None] / 2
        on = (np.abs(z) <= gripper.finger_breadth / 2) & (np.abs(y) <= gripper.max_width / 2)
        on &= (x >= -pad) & (x <= 0.0) & (np.abs(y) <= half_w)
        pos, neg = on & (y >= half_w - band), on & (y <= band - half_w)
        fills[rows, 0] = np.minimum(extent(x, pos), extent(x, neg)) / pad
        fills[rows, 1] = np.minimum(extent(z, pos), extent(z, neg)) / gripper.finger_breadth
    return fills


def test_the_compiled_tapers_are_the_numpy_ones_on_a_real_plans_grasps() -> None:
    scene = table_scene()
    options = PlanOptions(score=ScoreParams(scorer="analytic"), decline=DeclineParams(check_width=False))
    segmented = segment_scene(validate_points(scene, Limits()), options)
    sampled = sample_scene(segmented, options, np.random.default_rng(0))
    batch = sampled.candidates
    assert len(batch) > 50
    compiled = fingertip_tapers(batch, sampled.grasp_objects, BAXTER_ELECTRIC)
    reference = _tapers_by_numpy(batch, sampled.grasp_objects)
    assert np.abs(compiled - reference).max() <= 1e-9 and np.abs(reference).max() > 1e-3
    fills = pad_fills(batch, sampled.grasp_objects, BAXTER_ELECTRIC)
    fills_reference = _fills_by_numpy(batch, sampled.grasp_objects)
    assert np.abs(fills - fills_reference).max() <= 1e-9 and 0.0 < fills.mean() < 1.0


def test_a_model_reads_the_features_its_card_names() -> None:
    model = OnnxModel(BEFORE_TAPERS)
    rows = np.random.default_rng(0).uniform(0, 1, (4, len(FEATURE_NAMES))).astype(np.float32)
    names = model.card["feature_names"]
    own = np.ascontiguousarray(rows[:, [FEATURE_NAMES.index(n) for n in names]])
    expected = np.asarray(model.run({"features": own})).reshape(-1)
    assert np.allclose(predict_success(model, rows), np.clip(expected, 0, 1), atol=1e-6)


def _synthetic_trials(path: Path, rng: np.random.Generator, n_objects: int, *families: str) -> None:
    """Trials whose success depends on the approach: p = 0.9 straight down, 0.2 from the side.
    The objects are dealt to ``families`` in turn."""
    per_object, n = 24, 24 * n_objects
    features = rng.uniform(0, 1, (n, len(FEATURE_NAMES))).astype(np.float32)
    down = features[:, FEATURE_NAMES.index("approach_down")]
    success = rng.uniform(0, 1, n) < np.where(down > 0.5, 0.9, 0.2)
    np.savez(
        path,
        features=features,
        success=success,
        analytic_class=np.full(n, 3),
        analytic_score=rng.uniform(0, 1, n).astype(np.float32),  # says nothing about success here
        view_index=np.tile(np.repeat(np.arange(4), per_object // 4), n_objects),
        object_index=np.repeat(np.arange(n_objects), per_object),
        object_names=np.array([f"family/{families[i % len(families)]}/{i:04d}" for i in range(n_objects)]),
        object_family=np.array([families[i % len(families)] for i in range(n_objects)]),
        narrowest_width=np.full(n_objects, 0.03, np.float32),
        object_mass=np.linspace(0.02, 0.5, n_objects).astype(np.float32),
    )


def test_the_success_mlp_trains_exports_and_the_server_loader_reads_what_it_learnt(tmp_path: Path) -> None:
    rng = np.random.default_rng(5)
    _synthetic_trials(tmp_path / "train.npz", rng, 40, "convex_hull", "superquadric")
    _synthetic_trials(tmp_path / "test.npz", rng, 10, "blob")
    _synthetic_trials(tmp_path / "other.npz", rng, 6, "blob")  # more held-out trials (on a base box, say)
    out = tmp_path / "v1"
    metrics = success_train.main(
        ["--train", str(tmp_path / "train.npz"), "--test", str(tmp_path / "test.npz"), "--export", str(out)]
        + ["--epochs", "300", "--lr", "0.01", "--report", str(tmp_path / "report.json")]
        + ["--cross-family", "--cross-object", "--compare", str(SHIPPED), "--also-test", str(tmp_path / "other.npz")]
    )
    assert metrics == 0
    report = json.loads((tmp_path / "report.json").read_text())
    held_out = report["held_out_family"]
    # The labels depend on the approach only: the network finds it, the analytic score cannot.
    assert held_out["success_mlp"]["auc"] > 0.75 and held_out["analytic"]["auc"] < 0.65
    assert 0.0 <= report["default_min_p_success"] <= 1.0
    # Each training family left out in turn: the approach rule holds in both, so either is learnt
    # from the other; every offered trial of the family is scored once.
    cross = report["cross_family"]
    assert sorted(cross) == ["convex_hull", "superquadric"]
    assert sum(m["success_mlp"]["trials"] for m in cross.values()) == 40 * 24
    assert all(m["success_mlp"]["auc"] > 0.75 and m["analytic"]["auc"] < 0.65 for m in cross.values())
    # ... and by the objects' mass: every offered trial in one bin (the masses span 0.02-0.5 kg)
    for m in cross.values():
        assert sum(row["trials"] for row in m["by_mass"]) == m["success_mlp"]["trials"]
        assert all(row["trials"] > 0 for row in m["by_mass"])
    assert sum(row["trials"] for row in report["held_out_by_mass"]) == held_out["success_mlp"]["trials"]
    # half of each family's objects left out in turn: about half of its trials, none twice
    halves = report["cross_object"]
    assert sorted(halves) == ["convex_hull", "superquadric"]
    assert 0 < sum(m["success_mlp"]["trials"] for m in halves.values()) < 40 * 24
    assert all(m["success_mlp"]["auc"] > 0.75 for m in halves.values())
    # a model exported before, on the same held-out rows (it never saw these labels)
    compared = report["held_out_family_compare"][str(SHIPPED)]
    assert compared["trials"] == held_out["success_mlp"]["trials"] and 0.0 <= compared["brier"] <= 1.0
    # the other held-out file: the fit, the analytic score and the model exported before, on its rows
    other = report["also_tested"][str(tmp_path / "other.npz")]
    assert other["families"] == ["blob"] and other["success_mlp"]["auc"] > 0.75 and other["analytic"]["auc"] < 0.65
    assert other["compare"][str(SHIPPED)]["trials"] == other["success_mlp"]["trials"] == 6 * 24
    # the held-out calibration by grasp opening covers every offered trial once
    by_opening = report["held_out_by_opening"]
    assert sum(row["trials"] for row in by_opening["offered"]) == held_out["success_mlp"]["trials"]
    assert sum(row["trials"] for row in by_opening["ranked_first"]) == held_out["success_mlp"]["top1"]["views"]
    model = load_models({"success_model": str(out)}).success_model  # the server's own loader and slot
    assert model is not None and model.card["task"] == "grasp_success"
    assert model.card["feature_names"] == list(FEATURE_NAMES)
    assert model.card["metrics"]["onnx_parity_max_abs"] <= 1e-4
    rows = np.zeros((2, len(FEATURE_NAMES)), np.float32)
    rows[1, FEATURE_NAMES.index("approach_down")] = 1.0
    p = predict_success(model, rows)
    assert p[1] > p[0] + 0.3, p
    # it reads every feature, the pad fills too: a plan must work them out for it
    assert reads_pad_fills(model)
    rows[:, FEATURE_NAMES.index("pad_depth_fill")] = np.nan
    with pytest.raises(ValueError, match="not finite"):
        predict_success(model, rows)
    assert (out / "reliability.png").stat().st_size > 0
    card = (out / "MODEL_CARD.md").read_text()
    assert "held out family" in card and "| superquadric | 20 |" in card and "(exported before)" in card
    assert f"success_mlp, `{tmp_path / 'other.npz'}` (blob)" in card
    assert "0.3-1 kg" in card and "| half left out |" in card


def test_a_model_fitted_without_half_a_familys_objects_names_them(tmp_path: Path) -> None:
    rng = np.random.default_rng(6)
    _synthetic_trials(tmp_path / "train.npz", rng, 40, "convex_hull", "superquadric")
    args = ["--train", str(tmp_path / "train.npz"), "--epochs", "50", "--report", str(tmp_path / "report.json")]
    assert success_train.main([*args, "--leave-out-half", "superquadric"]) == 0
    left_out = json.loads((tmp_path / "report.json").read_text())["left_out_half"]
    names = np.array([f"family/{('convex_hull', 'superquadric')[i % 2]}/{i:04d}" for i in range(40)])
    expected = sorted(str(n) for n in names[success_train.half_of_objects(names)] if "superquadric" in n)
    assert left_out == {"family": "superquadric", "objects": expected} and 0 < len(expected) < 20
    with pytest.raises(SystemExit, match="blob"):
        success_train.main([*args, "--leave-out-half", "blob"])


def test_two_trials_files_fit_as_one_with_an_object_in_both_one_object(tmp_path: Path) -> None:
    rng = np.random.default_rng(8)
    _synthetic_trials(tmp_path / "a.npz", rng, 40, "convex_hull", "superquadric")
    # more views of the first 10 objects (the same names), as a second trials run makes them
    _synthetic_trials(tmp_path / "b.npz", rng, 10, "convex_hull", "superquadric")
    one, more = success_train.TrialRows.load(tmp_path / "a.npz"), success_train.TrialRows.load(tmp_path / "b.npz")
    both = success_train.TrialRows.load_all([tmp_path / "a.npz", tmp_path / "b.npz"])
    assert len(both.success) == len(one.success) + len(more.success)
    assert list(both.object_names) == list(one.object_names)  # b's objects are a's first ten
    assert np.array_equal(both.object_index[len(one.success) :], more.object_index)
    assert list(both.families) == list(one.families)
    # each file's views stay apart: 4 a view in a, 4 more of the same objects in b
    assert len(np.unique(both.view)) == len(np.unique(one.view)) + len(np.unique(more.view))
    report = tmp_path / "report.json"
    args = ["--train", str(tmp_path / "a.npz"), "--train", str(tmp_path / "b.npz"), "--epochs", "50"]
    assert success_train.main([*args, "--leave-out-half", "superquadric", "--report", str(report)]) == 0
    metrics = json.loads(report.read_text())
    # the half left out goes by name, so none of b's trials of those objects is fitted either
    left_rows = np.isin(both.object_names[both.object_index], metrics["left_out_half"]["objects"])
    fitted = ~left_rows & both.force_closure
    assert metrics["trials"]["fit"] + metrics["trials"]["validation"] == int(fitted.sum())


def test_a_model_fitted_without_a_feature_says_so_on_its_card_and_the_server_feeds_it_the_rest(
    tmp_path: Path,
) -> None:
    rng = np.random.default_rng(7)
    _synthetic_trials(tmp_path / "train.npz", rng, 20, "convex_hull")
    out = tmp_path / "model"
    args = ["--train", str(tmp_path / "train.npz"), "--epochs", "50", "--export", str(out)]
    assert success_train.main([*args, "--without-features", "object_volume,taper_pad"]) == 0
    model = load_models({"success_model": str(out)}).success_model
    assert model is not None
    names = [n for n in FEATURE_NAMES if n not in ("object_volume", "taper_pad")]
    assert model.card["feature_names"] == names and model.card["inputs"]["features"] == [-1, len(names)]
    p = predict_success(model, np.zeros((3, len(FEATURE_NAMES)), np.float32))  # the service's full rows
    assert p.shape == (3,) and ((p >= 0) & (p <= 1)).all()
    with pytest.raises(SystemExit):
        success_train.main([*args, "--without-features", "mass"])


def test_a_decreasing_feature_only_ever_lowers_p_success_past_the_training_range(tmp_path: Path) -> None:
    # The synthetic labels do not depend on gravity_torque at all: whatever the fit makes of it,
    # the exported graph must not raise p_success as the torque grows, far past the fitted [0, 1].
    rng = np.random.default_rng(8)
    _synthetic_trials(tmp_path / "train.npz", rng, 20, "convex_hull")
    out = tmp_path / "model"
    args = ["--train", str(tmp_path / "train.npz"), "--epochs", "80", "--export", str(out)]
    assert success_train.main([*args, "--without-features", "gravity_lever", "--decreasing", "gravity_torque"]) == 0
    model = load_models({"success_model": str(out)}).success_model
    assert model is not None and "gravity_lever" not in model.card["feature_names"]
    slopes = model.card["decreasing_features"]
    assert list(slopes) == ["gravity_torque"] and slopes["gravity_torque"] >= 0.0
    assert model.card["metrics"]["onnx_parity_max_abs"] <= 1e-4
    rows = np.tile(rng.uniform(0, 1, (1, len(FEATURE_NAMES))).astype(np.float32), (6, 1))
    rows[:, FEATURE_NAMES.index("gravity_torque")] = [0.0, 0.5, 1.0, 3.0, 10.0, 30.0]
    p = predict_success(model, rows)
    assert np.all(np.diff(p) <= 1e-7), p
    with pytest.raises(SystemExit):  # only a fitted feature can be decreasing
        success_train.main([*args, "--without-features", "gravity_torque", "--decreasing", "gravity_torque"])


# The shipped model --------------------------------------------------------------------
SHIPPED_NAME = MODEL_SLOTS["success_model"].default
SHIPPED = REPO_MODELS_DIR / SHIPPED_NAME
# The model before the tapers: 11 of the features, read by name from its card.
BEFORE_TAPERS = REPO_MODELS_DIR / "success_mlp" / "v1"


def test_the_shipped_card_matches_its_graph_and_its_network_on_a_real_plan() -> None:
    model = OnnxModel(SHIPPED)
    card = json.loads((SHIPPED / "model.json").read_text())
    # the features it reads, by name, all of them the service's (a model trained before a feature
    # was added reads the ones it knew, in the service's order)
    names = card["feature_names"]
    assert names == [n for n in FEATURE_NAMES if n in names] and card["inputs"]["features"] == [-1, len(names)]
    assert 0.0 <= card["default_min_p_success"] <= 1.0
    held_out = card["metrics"]["held_out_family"]
    assert held_out["success_mlp"]["trials"] > 0 and held_out["analytic"]["trials"] == held_out["success_mlp"]["trials"]
    # The ONNX graph against the same network in torch: the exported state is the card's.
    assert card["metrics"]["onnx_parity_max_abs"] <= 1e-4
    result = plan(table_scene(), PlanOptions(score=SUCCESS), models=LoadedModels(success_model=model))
    assert len(result.grasps) > 0
    assert np.allclose(result.grasps.p_success, result.grasps.scores, atol=1e-6)
    # a plan works the pad fills out only for a model that reads them
    assert reads_pad_fills(model) == any(n.startswith("pad_") for n in names)
    assert (np.diff(result.grasps.scores) <= 1e-7).all()


# The model that reads the object's rigid body (its volume and turning moment).
BODY_MODEL = REPO_MODELS_DIR / "success_mlp" / "v7"


def test_a_model_that_reads_the_body_weighs_the_pieces_of_a_split_object_together() -> None:
    """A peanut with a deep waist comes out as two objects and one body. The model that reads
    the body gives its grasps other p_success than with each piece its own body
    (``segment.body_depth`` 0), on the same grasps; the default model reads no body, so the
    depth changes nothing of its plan."""
    rendered = synthetic.render_point_cloud(synthetic.peanut(separation=0.046))
    camera = Transform.from_matrix(rendered.T_world_camera)
    body_model, default = OnnxModel(BODY_MODEL), OnnxModel(SHIPPED)
    assert reads_bodies(body_model) and not reads_bodies(default)

    def planned(model: OnnxModel, body_depth: float) -> Plan:
        options = PlanOptions(
            camera_pose=camera,
            score=SUCCESS,
            decline=DeclineParams(min_p_success=0.0),
            segment=replace(SegmentParams(), body_depth=body_depth),
        )
        return plan(rendered.points_world, options, models=LoadedModels(success_model=model))

    whole, pieces = planned(body_model, 0.02), planned(body_model, 0.0)
    assert len(whole.objects) == 2 and len(whole.grasps) > 0
    assert np.array_equal(whole.grasps.positions, pieces.grasps.positions)
    assert not np.allclose(whole.grasps.p_success, pieces.grasps.p_success)
    assert np.array_equal(planned(default, 0.02).grasps.array, planned(default, 0.0).grasps.array)


# The model that reads the pad fills.
PAD_FILL_MODEL = REPO_MODELS_DIR / "success_mlp" / "v8"


def test_a_model_that_reads_the_pad_fills_plans_on_them_and_the_default_never_needs_them() -> None:
    fills_model, default = OnnxModel(PAD_FILL_MODEL), OnnxModel(SHIPPED)
    assert reads_pad_fills(fills_model) and not reads_pad_fills(default)
    options = PlanOptions(score=SUCCESS, decline=DeclineParams(min_p_success=0.0))
    result = plan(table_scene(), options, models=LoadedModels(success_model=fills_model))
    p = result.grasps.p_success
    assert len(p) > 0 and np.isfinite(p).all() and ((p > 0) & (p <= 1)).all() and (np.diff(p) <= 1e-7).all()


# The model for objects that rest on another object.
STACKED = REPO_MODELS_DIR / MODEL_SLOTS["stacked_success_model"].default


def test_the_grasps_on_an_object_resting_on_another_are_the_stacked_models_to_score() -> None:
    """A 2.6 cm box on a 7 cm one, told apart by colour. Under "success" with both models
    loaded, the top's grasps get the stacked model's p_success and the base's the table
    model's, on the very grasps each model alone gives its object; ``versions`` names the
    stacked model. A scene with every object on the table never asks it: its plan is the
    one the table model alone gives."""
    scene = synthetic.box_on_box(
        lower=(0.045, 0.07, 0.07), upper=(0.04, 0.045, 0.026), offset_xy=(0.0, 0.0), yaw_upper=0.2
    )
    rendered = synthetic.render_point_cloud(scene)
    rgb = np.where((rendered.labels == 1)[:, None], [30, 30, 200], [200, 30, 30]).astype(np.uint8)
    # no pose NMS and no cap, so that one object's scores cannot strike out the other's grasps
    score = replace(SUCCESS, nms_distance=0.0, grasps_per_object=1000, max_grasps=10000)
    camera = Transform.from_matrix(rendered.T_world_camera)
    options = PlanOptions(camera_pose=camera, score=score, decline=DeclineParams(min_p_success=0.0))
    table_model, stacked_model = OnnxModel(SHIPPED), OnnxModel(STACKED)
    both = LoadedModels(success_model=table_model, stacked_success_model=stacked_model)
    mixed = plan(rendered.points_world, options, rgb=rgb, models=both)
    alone = {
        name: plan(rendered.points_world, options, rgb=rgb, models=LoadedModels(success_model=model))
        for name, model in (("table", table_model), ("stacked", stacked_model))
    }
    top = max(mixed.objects, key=lambda o: o.top_height)
    assert len(mixed.objects) == 2 and top.decline_code == "NOT_DECLINED"

    def rows(result: Plan, on_top: bool) -> np.ndarray:
        grasps = result.grasps[(result.grasps.object_ids == top.id) == on_top]
        return np.unique(grasps.array, axis=0)  # as a set: the order across objects differs

    for on_top, name in ((True, "stacked"), (False, "table")):
        assert len(rows(mixed, on_top)) > 0
        np.testing.assert_array_equal(rows(mixed, on_top), rows(alone[name], on_top))
    assert not np.array_equal(rows(mixed, True), rows(alone["table"], True))  # the top's p_success moved
    assert mixed.versions["stacked_success_model"] == MODEL_SLOTS["stacked_success_model"].default
    assert "stacked_success_model" not in alone["table"].versions
    on_table = plan(table_scene(), PlanOptions(score=SUCCESS), models=both)
    table_alone = plan(table_scene(), PlanOptions(score=SUCCESS), models=LoadedModels(success_model=table_model))
    assert "stacked_success_model" not in on_table.versions
    np.testing.assert_array_equal(on_table.grasps.array, table_alone.grasps.array)


def test_the_success_scorer_ranks_by_p_success_and_declines_below_the_cards_default() -> None:
    models = load_models({"success_model": SHIPPED_NAME})
    result = plan(table_scene(), PlanOptions(score=SUCCESS), models=models)
    p = result.grasps.p_success
    assert len(p) > 0 and ((p > 0) & (p <= 1)).all() and (np.diff(p) <= 1e-7).all()
    assert result.versions["success_model"] == SHIPPED_NAME and "score.success" in result.timings_ms
    assert "grasp_success" not in result.versions  # the calibration gave this plan nothing
    # The card's default applies when the request sets none: an object is declined exactly when
    # its best p_success is below it.
    default = float(models.success_model.card["default_min_p_success"])  # type: ignore[union-attr]
    off = plan(table_scene(), PlanOptions(score=SUCCESS, decline=DeclineParams(min_p_success=0.0)), models=models)
    best = {i: off.grasps.p_success[off.grasps.object_ids == i].max() for i in set(off.grasps.object_ids.tolist())}
    declined = {o.id for o in result.objects if o.decline_code == "BELOW_MIN_P_SUCCESS"}
    assert declined == {i for i, b in best.items() if b < default}
    everything = plan(
        table_scene(), PlanOptions(score=SUCCESS, decline=DeclineParams(min_p_success=1.0)), models=models
    )
    assert len(everything.grasps) == 0 and all(o.decline_code == "BELOW_MIN_P_SUCCESS" for o in everything.objects)
    # A request that names no scorer gets "success" where the model is loaded, "analytic" where not;
    # other scorers do not name the model they did not use.
    assert plan(table_scene(), models=models).versions["scorer"] == "success"
    assert plan(table_scene()).versions["scorer"] == "analytic"
    analytic = plan(table_scene(), PlanOptions(score=ScoreParams(scorer="analytic")), models=models)
    assert "success_model" not in analytic.versions


def test_the_success_scorer_without_the_model_is_the_requests_error() -> None:
    with pytest.raises(InvalidArgument) as error:
        plan(table_scene(), PlanOptions(score=SUCCESS))
    assert error.value.field == "score.scorer" and "executed-success model" in error.value.message


def test_the_network_is_the_card_parameters_say() -> None:
    card = json.loads((SHIPPED / "model.json").read_text())
    names = card["feature_names"]
    decreasing = tuple(names.index(n) for n in card.get("decreasing_features", {}))
    net = SuccessMLP(n_features=len(names), decreasing=decreasing)
    assert sum(p.numel() for p in net.parameters()) == card["parameters"]
    out = Probability(net.eval())(torch.zeros(3, len(card["feature_names"])))
    assert out.shape == (3, 1) and ((out > 0) & (out < 1)).all()


# Both transports ----------------------------------------------------------------------
@pytest.fixture(scope="module")
def server(tmp_path_factory: pytest.TempPathFactory) -> Iterator[LocalServer]:
    log = tmp_path_factory.mktemp("success_server") / "serve.log"
    args = ["--grasp-quality-model", "none", "--log-level", "warning"]
    with LocalServer(log, extra_args=args, ready_timeout_s=READY_TIMEOUT_S) as running:
        yield running


def test_the_success_scorer_on_both_transports(server: LocalServer) -> None:
    options = {"scorer": "success", "decline": {"min_p_success": 0.0}}
    with RestClient(server.http_url, timeout=60.0) as rest, GrpcClient(server.grpc_target, timeout=60.0) as grpc_:
        responses = [client.plan(table_scene(), options) for client in (rest, grpc_)]
        for response in responses:
            p = [g["p_success"] for g in response["grasps"]]
            assert p and all(0.0 < v <= 1.0 for v in p) and all(a >= b for a, b in zip(p, p[1:])), p
            assert response["versions"]["success_model"] == SHIPPED_NAME
        assert [g["p_success"] for g in responses[0]["grasps"]] == [g["p_success"] for g in responses[1]["grasps"]]
        for client in (rest, grpc_):  # an unknown scorer names the field and what is known
            with pytest.raises(PlanError) as error:
                client.plan(table_scene(), {"scorer": "oracle"})
            assert error.value.code == "INVALID_ARGUMENT" and "success" in error.value.message
        assert rest.ready()


def test_a_top_on_a_base_is_scored_by_the_stacked_model_on_both_transports(server: LocalServer) -> None:
    """The server loads both success models by default. A short box on a box, with colours:
    both transports name the stacked model in ``versions`` and give the same p_success, and
    the top's grasps are there."""
    scene = synthetic.box_on_box(
        lower=(0.045, 0.07, 0.07), upper=(0.04, 0.045, 0.026), offset_xy=(0.0, 0.0), yaw_upper=0.2
    )
    rendered = synthetic.render_point_cloud(scene)
    rgb = np.where((rendered.labels == 1)[:, None], [30, 30, 200], [200, 30, 30]).astype(np.uint8)
    pose = pose_from_transform(rendered.T_world_camera)
    options = {"scorer": "success", "decline": {"min_p_success": 0.0}}
    with RestClient(server.http_url, timeout=60.0) as rest, GrpcClient(server.grpc_target, timeout=60.0) as grpc_:
        responses = [
            client.plan(rendered.points_world.astype("<f4"), options, camera_pose=pose, rgb=rgb)
            for client in (rest, grpc_)
        ]
    for response in responses:
        assert response["versions"]["stacked_success_model"] == MODEL_SLOTS["stacked_success_model"].default
        assert response["versions"]["success_model"] == SHIPPED_NAME
        top = max(response["objects"], key=lambda o: o["top_height"])
        assert any(g["object_id"] == top["id"] for g in response["grasps"])
    assert [g["p_success"] for g in responses[0]["grasps"]] == [g["p_success"] for g in responses[1]["grasps"]]


def test_calibration_by_opening_bins_the_trials_by_their_opening() -> None:
    max_width = 0.05
    opening_cm = np.array([2.0, 2.5, 4.2, 5.6, 5.7, 5.75])
    success = np.array([True, True, False, False, True, False])
    p = np.array([0.9, 0.7, 0.4, 0.8, 0.6, 0.7])
    rows = success_train.by_opening(p, 1 - p, success, opening_cm / 100 / max_width, max_width)
    by_bin = {tuple(row["opening_cm"]): row for row in rows}
    assert by_bin[(0.0, 3.0)]["trials"] == 2 and by_bin[(0.0, 3.0)]["success"] == 1.0
    assert by_bin[(4.0, 4.5)]["success"] == 0.0 and by_bin[(4.5, 5.0)]["trials"] == 0
    limit = by_bin[(5.5, 10.0)]
    assert limit["trials"] == 3 and abs(limit["success"] - 1 / 3) < 1e-12
    assert abs(limit["success_mlp_p"] - 0.7) < 1e-12 and abs(limit["analytic_p"] - 0.3) < 1e-12
