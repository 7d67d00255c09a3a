"""SOCN: the visible volume (Eq. 4), the shared numpy preprocessing, a tiny training
step with export parity (real torch, real onnxruntime through OnnxModel), training
over seeds and the export that picks between SOCN and its pool head, and the shipped
models/socn on clean synthetic clouds rendered by service.scenes.synthetic and
segmented by the service's own stages."""

from __future__ import annotations

import json
import time
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from models.onnx_export import PARITY_TOLERANCE, check_parity
from models.socn.export import base_card, choose, export_graph, load_checkpoint, seed_summary
from models.socn.export import main as export_main
from models.socn.network import SOCN, SOCNConfig, WithSoftmax
from models.socn.train import main as train_main
from models.socn.train import train_one
from service.core.params import PlanOptions
from service.core.transform import Transform
from service.pipeline.objects import ObjectCloud
from service.pipeline.run import segment_scene
from service.pipeline.shape_classes import (
    INPUT_NAMES,
    SHAPE_CLASSES,
    VISIBLE_VOLUME_DS,
    VISIBLE_VOLUME_DZ,
    ClassifierInputParams,
    classify_objects,
    farthest_point_sample,
    prepare_classifier_input,
    squared_distances,
    stack_inputs,
    visible_volume,
)
from service.runtime.model_slots import MODEL_SLOTS
from service.runtime.onnx_model import OnnxModel
from service.scenes import synthetic

MODELS_DIR = Path(__file__).resolve().parent.parent / "models"
SHIPPED = MODELS_DIR / MODEL_SLOTS["shape_classifier"].default  # what graspd serve loads
DS, DZ = VISIBLE_VOLUME_DS, VISIBLE_VOLUME_DZ


def _solid_box(a: float, b: float, c: float, offset: np.ndarray, step: float = 0.001) -> np.ndarray:
    g = np.mgrid[0:a:step, 0:b:step, 0:c:step].reshape(3, -1).T
    return g + offset


def _solid_cylinder(r: float, h: float, offset: np.ndarray, step: float = 0.001) -> np.ndarray:
    g = np.mgrid[-r:r:step, -r:r:step, 0:h:step].reshape(3, -1).T
    return g[np.hypot(g[:, 0], g[:, 1]) <= r] + offset


def test_visible_volume_of_a_sheet_is_exact() -> None:
    # a 4 x 4 cm sheet inside one slice, aligned with the 5 mm grid: 8 x 8 cells
    sheet = np.mgrid[0:0.04:0.001, 0:0.04:0.001].reshape(2, -1).T
    sheet = np.column_stack([sheet, np.full(len(sheet), 0.0025)])
    assert visible_volume(sheet) == pytest.approx(64 * DS * DS * DZ)
    assert visible_volume(np.zeros((0, 3))) == 0.0


@pytest.mark.parametrize("dims", [(0.04, 0.06, 0.03), (0.025, 0.1, 0.07)])
def test_visible_volume_of_solid_boxes(dims: tuple[float, float, float]) -> None:
    a, b, c = dims
    v = visible_volume(_solid_box(a, b, c, np.array([0.0013, -0.0021, 0.0007])))
    # every cell the box touches is counted: at most one extra cell layer on each side
    assert (a - 2 * DS) * (b - 2 * DS) * (c - 2 * DZ) < a * b * c <= v <= (a + 2 * DS) * (b + 2 * DS) * (c + 2 * DZ)
    assert v == pytest.approx(a * b * c, rel=0.6)


@pytest.mark.parametrize("r, h", [(0.025, 0.08), (0.015, 0.1)])
def test_visible_volume_of_solid_cylinders(r: float, h: float) -> None:
    v = visible_volume(_solid_cylinder(r, h, np.array([0.0011, 0.0023, 0.0004])))
    assert np.pi * (r - 2 * DS) ** 2 * (h - 2 * DZ) < v <= np.pi * (r + 2 * DS) ** 2 * (h + 2 * DZ)


def test_visible_volume_shrinks_when_part_is_hidden() -> None:
    box = _solid_box(0.04, 0.04, 0.04, np.zeros(3), step=0.002)
    assert visible_volume(box[box[:, 0] < 0.02]) < 0.6 * visible_volume(box)


def test_preprocessing_shapes_ranges_and_determinism() -> None:
    params = ClassifierInputParams()
    M, K = params.num_centroids, params.neighbors
    rng = np.random.default_rng(0)
    for n in (7, 100, 900):
        cloud = rng.uniform(0.0, 0.05, (n, 3)) + [0.6, 0.0, 0.0]
        a, b = prepare_classifier_input(cloud), prepare_classifier_input(cloud.copy())
        assert {k: v.shape for k, v in a.items()} == {
            "grouped_xyz": (M, K, 3),
            "grouped_points": (M, K, 3),
            "grouped_density": (M, K, 1),
            "visible_volume": (1,),
        }
        assert all(v.dtype == np.float32 for v in a.values())
        assert all(np.array_equal(a[k], b[k]) for k in a)
        # neighbours within the ball (radius-normalised), the first is the centroid itself
        assert np.linalg.norm(a["grouped_xyz"], axis=-1).max() <= 1.0 + 1e-5
        assert np.abs(a["grouped_xyz"][:, 0]).max() == 0.0
        # unit sphere, centroids ordered by height, density scale in (0, 1] with a 1 in every group
        assert np.linalg.norm(a["grouped_points"], axis=-1).max() <= 1.0 + 1e-5
        assert np.all(np.diff(a["grouped_points"][:, 0, 2]) >= 0)
        d = a["grouped_density"][..., 0]
        assert d.min() > 0 and np.allclose(d.max(axis=1), 1.0)
        assert a["visible_volume"][0] == pytest.approx(visible_volume(cloud), rel=1e-6)
    batch = stack_inputs([prepare_classifier_input(rng.uniform(0, 0.05, (50, 3))) for _ in range(3)])
    assert set(batch) == set(INPUT_NAMES) and batch["grouped_xyz"].shape == (3, M, K, 3)
    with pytest.raises(ValueError):
        prepare_classifier_input(np.zeros((0, 3)))


def test_preprocessing_is_fast() -> None:
    cloud = np.random.default_rng(1).uniform(0.0, 0.06, (600, 3))
    prepare_classifier_input(cloud)
    times = []
    for _ in range(15):
        start = time.process_time()
        prepare_classifier_input(cloud)
        times.append(time.process_time() - start)
    # CPU time of this process, which other processes' load does not inflate (wall
    # time does); ~2 ms on one core of an x86_64 CPU, so the bound has room to spare.
    assert np.median(times) < 0.015


def _partial_shape(kind: str, rng: np.random.Generator) -> np.ndarray:
    """A crude camera-side surface of a box / cylinder / pyramid (table frame, m)."""
    u = rng.uniform(size=(400, 2))
    if kind == "cube":
        pts = np.column_stack([u[:, 0] * 0.04, u[:, 1] * 0.05, np.full(400, 0.04)])
        pts[:150, 2], pts[:150, 0] = u[:150, 0] * 0.04, 0.0
    elif kind == "cylinder":
        a = u[:, 0] * np.pi
        pts = np.column_stack([0.02 * np.cos(a), 0.02 * np.sin(a), u[:, 1] * 0.08])
    else:
        h = u[:, 1] * 0.05
        pts = np.column_stack([(u[:, 0] - 0.5) * 0.045 * (1 - h / 0.05), -0.0225 * (1 - h / 0.05), h])
    return pts + rng.normal(0, 0.001, pts.shape)


def test_tiny_training_step_export_parity_and_serving(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    rng = np.random.default_rng(0)
    kinds = ["cube", "cylinder", "pyramid"] * 12
    clouds = [_partial_shape(k, rng) for k in kinds]
    inputs = stack_inputs([prepare_classifier_input(c) for c in clouds])
    split = np.array(["train"] * 30 + ["test"] * 6)
    data = {
        **inputs,
        "labels": np.array([SHAPE_CLASSES.index(k) for k in kinds]),
        "is_train": split == "train",
        "is_val": np.zeros(36, bool) | (np.arange(36) < 3),
        "is_test": split == "test",
    }
    data["is_train"] &= ~data["is_val"]
    torch.manual_seed(0)
    before = SOCN(SOCNConfig())  # train_one seeds torch the same way: its initial weights
    log = train_one("socn", data, tmp_path, epochs=1, batch=8, lr=1e-3, seed=0)
    assert len(log["epochs"]) == 1 and np.isfinite(log["epochs"][0]["loss"]) and log["test"]["count"] == 6
    checkpoint = torch.load(tmp_path / "socn" / "checkpoint.pt", weights_only=True)
    net = load_checkpoint(tmp_path / "socn" / "checkpoint.pt")
    moved = max(float((a - b).abs().max()) for a, b in zip(net.state_dict().values(), before.state_dict().values()))
    assert checkpoint["epoch"] == 1 and moved > 0  # the step changed the weights

    model_dir = tmp_path / "model"
    card = base_card("test", ClassifierInputParams())
    assert list(card["inputs"]) == list(INPUT_NAMES) and card["outputs"] == {"probabilities": [-1, len(SHAPE_CLASSES)]}
    model = export_graph(net, model_dir, card)  # the server's loader has checked the card against the graph
    assert check_parity(WithSoftmax(net), model, inputs, batch_sizes=(1, 7, 36)) <= PARITY_TOLERANCE
    objects = [ObjectCloud(id=i, points=c, normals=np.zeros_like(c)) for i, c in enumerate(clouds[:5])]
    labels = classify_objects(objects, model)
    assert len(labels) == 5 and classify_objects([], model) == []
    with torch.no_grad():
        expected = torch.softmax(net(*[torch.from_numpy(inputs[k][:5]) for k in INPUT_NAMES]), -1).numpy()
    for label, row in zip(labels, expected):
        assert label.shape_class == SHAPE_CLASSES[int(row.argmax())]
        assert label.confidence == pytest.approx(float(row.max()), abs=PARITY_TOLERANCE)
        assert (
            sum(label.probabilities.values()) == pytest.approx(1.0, abs=1e-5)
            and tuple(label.probabilities) == SHAPE_CLASSES
        )
    assert len(classify_objects(objects[:1], model)) == 1  # the batch axis is dynamic


def _tiny_dataset(path: Path, rng: np.random.Generator) -> None:
    """A dataset file as ``models.socn.dataset`` writes it (and its summary.json), from
    crude partial shapes: 12 scenes of 3 segments, scenes 4 and 9 the test split."""
    kinds = ["cube", "cylinder", "pyramid"] * 12
    clouds = [_partial_shape(k, rng).astype(np.float32) for k in kinds]
    scene = np.repeat(np.arange(12), 3)
    split = np.where(scene % 5 == 4, "test", "train")
    arrays: dict[str, Any] = {
        "points": np.concatenate(clouds),
        "offsets": np.cumsum([0] + [len(c) for c in clouds]),
        "labels": np.array([SHAPE_CLASSES.index(k) for k in kinds]),
        "split": split,
        "scene": scene,
        "recipe": np.full(len(kinds), "procedural"),
        "object": np.array([f"procedural/{k}" for k in kinds]),
        "noise": np.full(len(kinds), 0.001),
    }
    arrays |= stack_inputs([prepare_classifier_input(c.astype(np.float64)) for c in clouds])
    np.savez(path, **arrays)
    per_split = {
        name: {c: int(((split == name) & (np.array(kinds) == c)).sum()) for c in SHAPE_CLASSES}
        for name in ("train", "test")
    }
    summary = {"command": "python -m models.socn.dataset", "scenes": 12, "samples": len(kinds), "dropped": {}}
    (path.parent / "summary.json").write_text(json.dumps(summary | {"per_split": per_split}))


def test_seeds_are_summarised_and_the_better_head_by_validation_is_shipped(tmp_path: Path) -> None:
    """Two seeds of SOCN and its PointConv pool head, one epoch each, exported: the card
    gives each model's accuracy by seed with mean and sd, ships the head whose mean
    validation accuracy is higher (from its best seed), and the pool head, which reads no
    visible volume, exports a graph without that input that the server still runs."""
    torch.set_num_threads(1)
    data = tmp_path / "data" / "tiny.npz"
    data.parent.mkdir()
    _tiny_dataset(data, np.random.default_rng(0))
    runs = [tmp_path / f"seed{seed}" for seed in (0, 1)]
    for seed, run in enumerate(runs):
        argv = ["--data", str(data), "--out", str(run), "--models", "socn,pointconv", "--epochs", "1", "--batch", "8"]
        assert train_main([*argv, "--seed", str(seed)]) == 0
    results = [json.loads((run / "results.json").read_text()) for run in runs]
    summary = seed_summary(results)
    assert set(summary) == {"socn", "pointconv"}
    for name, row in summary.items():
        test = [r["models"][name]["test"]["accuracy"] for r in results]
        assert row["test"] == test and row["test_mean"] == pytest.approx(np.mean(test))
        assert row["test_sd"] == pytest.approx(np.std(test, ddof=1)) and row["seeds"] == [0, 1]
    shipped, index = choose(summary, "auto")
    assert summary[shipped]["val_mean"] == max(summary[n]["val_mean"] for n in ("socn", "pointconv"))
    assert index == int(np.argmax(summary[shipped]["val"]))

    for ship in ("pointconv", "socn"):
        argv = [*sum((["--run", str(r)] for r in runs), []), "--data", str(data), "--ship", ship]
        assert export_main([*argv, "--version", ship, "--models-dir", str(tmp_path / "models")]) == 0
        directory = tmp_path / "models" / ship
        card = json.loads((directory / "model.json").read_text())
        assert card["architecture"] == ship
        # as JSON: the tiny set has no "other" segment, so that recall is NaN, which equals nothing
        assert json.dumps(card["metrics"]["seeds"], sort_keys=True) == json.dumps(summary, sort_keys=True)
        assert list(card["inputs"]) == list(INPUT_NAMES if ship == "socn" else INPUT_NAMES[:3])
        # the paper's setting (three classes, no "other"): counted from the confusion and re-predicted
        metrics, best_seed = card["metrics"], choose(summary, ship)[1]
        assert metrics["paper_classes_accuracy"] == pytest.approx(summary[ship]["paper_classes_test"][best_seed])
        assert 0.0 <= metrics["three_way_accuracy"] <= 1.0 and metrics["other_taken_for_a_shape"] == {}
        model = OnnxModel(directory)  # the server's loader checks the card against the graph
        clouds = [_partial_shape(k, np.random.default_rng(1)) for k in ("cube", "pyramid")]
        objects = [ObjectCloud(id=i, points=c, normals=np.zeros_like(c)) for i, c in enumerate(clouds)]
        assert [label.shape_class in SHAPE_CLASSES for label in classify_objects(objects, model)] == [True, True]
        assert " ± " in (directory / "MODEL_CARD.md").read_text()
    with pytest.raises(SystemExit, match="not trained in every run"):
        choose({"socn": summary["socn"]}, "pointconv")


@pytest.mark.parametrize("version", sorted({"socn/v1", SHIPPED.relative_to(MODELS_DIR).as_posix()}))
def test_shipped_model_card_and_clean_synthetic_shapes(version: str) -> None:
    """Every shape classifier in the tree (the default and the one it replaced)."""
    directory = MODELS_DIR / version
    model = OnnxModel(directory)
    card = json.loads((directory / "model.json").read_text())
    assert card["name"] == "socn" and card["task"] == "shape_classification" and model.classes == SHAPE_CLASSES
    assert card["metrics"]["parity_max_abs_diff"] <= 1e-4 and (directory / "model.onnx").stat().st_size < 10 * 2**20
    expected = {"box": "cube", "cylinder": "cylinder", "pyramid": "pyramid"}
    right, total = 0, 0
    for seed in (0, 1, 2, 3):
        scene = synthetic.standard_scene(seed)
        rendered = synthetic.render_point_cloud(scene)
        segmented = segment_scene(
            rendered.points_world.astype(np.float64),
            PlanOptions(camera_pose=Transform.from_matrix(rendered.T_world_camera)),
        )
        labels = classify_objects(segmented.objects, model)
        T_cloud_table = segmented.T_table_cloud.inverse()
        tree = cKDTree(rendered.points_world)
        for obj, label in zip(segmented.objects, labels, strict=True):
            truth = rendered.labels[tree.query(T_cloud_table.apply(obj.points))[1]]
            kind = scene.objects[int(np.bincount(truth[truth >= 0]).argmax())].kind
            if kind in expected:
                total += 1
                right += label.shape_class == expected[kind]
    # v1 gets 19 of these 20 (a short cylinder, 6 cm tall, seen as a cube), v2 all 20; a model
    # that classifies clean shapes no better than its held-out accuracy fails here
    print(f"\n{version}: {right}/{total} clean synthetic shapes right")
    assert total >= 16
    assert right >= 0.9 * total, f"{right}/{total} clean synthetic boxes / cylinders / pyramids classified right"


def test_farthest_point_sample_is_the_greedy_loop() -> None:
    points = np.random.default_rng(3).normal(size=(300, 3))
    pair = squared_distances(points, points)
    expected = [int(np.argmax(((points - points.mean(axis=0)) ** 2).sum(axis=1)))]
    nearest = pair[expected[0]].copy()
    while len(expected) < 40:
        expected.append(int(np.argmax(nearest)))
        nearest = np.minimum(nearest, pair[expected[-1]])
    np.testing.assert_array_equal(farthest_point_sample(points, 40, pair), expected)
    assert len(set(expected)) == 40


def test_squared_distances_are_the_whole_array_form() -> None:
    rng = np.random.default_rng(5)
    a, b = rng.normal(size=(256, 3)) * 0.05, rng.normal(size=(40, 3)) * 0.05
    for x, y in ((a, a), (a, b)):
        whole = np.maximum(
            (x * x).sum(axis=1)[:, None] + (y * y).sum(axis=1)[None, :] - 2.0 * (x @ y.T), 0.0
        )  # BLAS's product: bit for bit where it chains fused multiply-adds (the plans' fingerprints check that)
        got = squared_distances(x, y)
        assert got.shape == whole.shape and (got >= 0.0).all()
        np.testing.assert_allclose(got, whole, rtol=0, atol=1e-15)
    assert (np.diag(squared_distances(a, a)) <= 1e-15).all()  # a point from itself
