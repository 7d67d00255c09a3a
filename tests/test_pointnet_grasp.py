"""PointNet grasp-quality model: training end to end, ONNX export parity, the shipped model.

Training and export need torch (the ``train`` extra, which ``make test`` installs);
the shipped-model test itself needs only onnxruntime, as the server.
"""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import numpy as np
import pytest
import torch

from models.onnx_export import PARITY_TOLERANCE, max_abs_difference
from models.pointnet_grasp.ablate import ablate
from models.pointnet_grasp.data import load_dataset
from models.pointnet_grasp.export import export, random_crops
from models.pointnet_grasp.metrics import CLASSES, analytic_prediction
from models.pointnet_grasp.network import PointNetConfig, ProbabilityModel
from models.pointnet_grasp.train import TrainConfig, load_checkpoint, parse_config, train
from service.core.grasp import LEARNED_CLASSES
from service.pipeline.learned_quality import CROP, predict_quality
from service.runtime.onnx_model import OnnxModel

SHIPPED = Path(__file__).resolve().parents[1] / "models" / "pointnet_grasp" / "v1"
FRICTION_BINS = {5: (0.1, 0.2), 4: (0.3, 0.4), 3: (0.5, 0.6), 2: (0.7, 0.8), 1: (0.9, 1.0)}  # class -> mu range


def wedge_crops(n: int, rng: np.random.Generator, num_points: int = 256) -> tuple[np.ndarray, np.ndarray]:
    """Closing-region-like crops of two planar faces whose normals make angle atan(mu)
    with the closing axis (y): a two-contact grasp that closes at friction mu exactly,
    so the class is a function of the geometry. Coordinates as the service's crop
    (grasp frame / 0.03 m: x in [-1.2, 0], |z| <= 0.35)."""
    labels = rng.integers(1, LEARNED_CLASSES + 1, n)
    crops = np.zeros((n, num_points, 3), np.float32)
    for i, c in enumerate(labels):
        mu = rng.uniform(*FRICTION_BINS[int(c)])
        half_width = rng.uniform(0.3, 0.9)
        x = rng.uniform(-1.2, 0.0, num_points)
        z = rng.uniform(-0.35, 0.35, num_points)
        side = np.where(np.arange(num_points) % 2 == 0, 1.0, -1.0)
        # Face through (x0, +-half_width) tilted by atan(mu) in the x-y plane: |y| = w + mu (x - x0).
        y = side * (half_width + mu * (x + 0.6))
        crops[i] = np.stack([x, y, z], axis=1) + rng.normal(0, 0.01, (num_points, 3))
    return crops, labels


def write_tiny_dataset(path: Path, seed: int = 0, per_object: int = 40, objects: int = 10) -> Path:
    """A tiny file of the generator's format: ``objects`` objects, 8 train / 2 test."""
    rng = np.random.default_rng(seed)
    crops, labels = wedge_crops(per_object * objects, rng)
    np.savez(
        path,
        points=crops,
        label=labels.astype(np.int64),
        mu_min=np.zeros(len(labels), np.float32),
        hard_negative=np.zeros(len(labels), bool),
        analytic_class=rng.integers(0, LEARNED_CLASSES + 1, len(labels)),
        object_index=np.repeat(np.arange(objects), per_object),
        object_names=np.array([f"wedge_{i}" for i in range(objects)]),
        object_split=np.array(["train"] * (objects - 2) + ["test"] * 2),
        meta=json.dumps({"synthetic": "wedges"}),
    )
    return path


TINY: dict[str, Any] = {
    "global_dim": 32,
    "tnet_conv": (16, 16, 32),
    "tnet_fc": (32, 16),
    "head_fc": (32, 16),
    "mlp1": (16, 16),
    "mlp2": (16, 32),
    "point_stride": 2,
}


def test_training_runs_end_to_end_and_resumes(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    data = write_tiny_dataset(tmp_path / "tiny.npz")
    net_config = PointNetConfig(**TINY)
    out = tmp_path / "run"
    first = train(data, out, net_config, TrainConfig(epochs=1, seed=3), progress=False)
    log = json.loads((out / "log.json").read_text())
    epoch_one = log["history"]
    assert [h["epoch"] for h in epoch_one] == [1]
    assert log["data"]["train"]["samples"] == 320 and log["data"]["test"]["samples"] == 80
    assert (out / "checkpoint.pt").is_file() and (out / "curves.png").stat().st_size > 1000
    assert first["test"]["n"] == 80 and sum(first["test"]["support"].values()) == 80
    # Resume: a second call with more epochs continues from the checkpoint (epoch 2 onwards).
    summary = train(data, out, net_config, TrainConfig(epochs=6, seed=3), progress=False)
    log = json.loads((out / "log.json").read_text())
    assert [h["epoch"] for h in log["history"]] == [1, 2, 3, 4, 5, 6]
    assert log["history"][:1] == epoch_one  # kept from the first run, not retrained
    # The wedges' class is their geometry: six epochs must beat chance (0.2) on the held-out objects clearly.
    assert summary["test"]["accuracy"] > 0.4, summary["test"]
    net, state = load_checkpoint(out / "checkpoint.pt")
    assert state["epoch"] == 6 and net.config == net_config
    # A second stage from those weights (new optimiser, lower lr) records where it started.
    stage = train(
        data,
        tmp_path / "stage2",
        net_config,
        TrainConfig(epochs=1, lr=0.0005, seed=3),
        progress=False,
        init_from=out / "checkpoint.pt",
    )
    _, state2 = load_checkpoint(tmp_path / "stage2" / "checkpoint.pt")
    assert state2["init_from"]["epochs"] == 6 and stage["test"]["accuracy"] > 0.4


def test_export_parity_and_card(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    data = write_tiny_dataset(tmp_path / "tiny.npz", per_object=12)
    run = tmp_path / "run"
    train(
        data,
        run,
        PointNetConfig(**{**TINY, "attention": "n", "attention_position": "III"}),
        TrainConfig(epochs=1),
        progress=False,
    )
    out = tmp_path / "v1"
    card = export(run / "checkpoint.pt", out, data=data, latency_seconds=0.05)
    parity = card["metrics"]["onnx_parity_max_abs_diff"]
    assert parity["random"] <= PARITY_TOLERANCE and parity["held_out"] <= PARITY_TOLERANCE
    assert json.loads((out / "model.json").read_text()) == card  # the card on disk is the one returned
    assert card["outputs"] == {"probabilities": [-1, LEARNED_CLASSES]} and card["classes"] == [str(c) for c in CLASSES]
    assert set(card["metrics"]["latency"]) == {"1", "64", "1024"} and (out / "confusion.png").is_file()
    # The server's loader accepts the card and graph, and its output are probabilities.
    model = OnnxModel(out)
    net, _ = load_checkpoint(run / "checkpoint.pt")
    for batch in (1, 7):  # the batch axis is dynamic
        crops = random_crops(batch, 256, seed=batch + 10)
        assert max_abs_difference(ProbabilityModel(net), model, {"points": crops}, batch) <= PARITY_TOLERANCE
    probabilities = predict_quality(model, random_crops(7, 256, seed=1))
    assert probabilities.shape == (7, LEARNED_CLASSES)
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)
    assert (out / "MODEL_CARD.md").read_text().count("| 1024 |") == 1


def test_shipped_model_matches_its_card_and_runs() -> None:
    model = OnnxModel(SHIPPED)  # checks the card's input / output names and shapes against the graph
    card = model.card
    assert (card["name"], card["version"], card["task"]) == ("pointnet_grasp", "v1", "grasp_quality")
    assert card["inputs"] == {"points": [-1, CROP.num_points, 3]}
    assert card["outputs"] == {"probabilities": [-1, LEARNED_CLASSES]}
    assert model.classes == tuple(str(c) for c in CLASSES) == ("1", "2", "3", "4", "5")
    graph_input = model.session.get_inputs()[0]
    assert (
        graph_input.name == "points"
        and graph_input.shape[1:] == [CROP.num_points, 3]
        and not isinstance(graph_input.shape[0], int)
    )
    # The crop the server makes is the one the model was trained on.
    for key, value in CROP.preprocessing().items():
        assert card["preprocessing"][key] == value, key
    assert 0.0 < card["metrics"]["held_out_accuracy"] <= 1.0
    assert (SHIPPED / "model.onnx").stat().st_size < 10 * 2**20
    crops = np.random.default_rng(0).normal(0, 0.6, (3, CROP.num_points, 3)).astype(np.float32)
    probabilities = model.run({"points": crops})
    assert probabilities.shape == (3, LEARNED_CLASSES)
    np.testing.assert_allclose(probabilities.sum(axis=1), 1.0, atol=1e-5)
    assert model.run({"points": crops[:1]}).shape == (1, LEARNED_CLASSES)


def test_ablation_table_rows_and_analytic_baseline(tmp_path: Path) -> None:
    torch.set_num_threads(1)
    data = load_dataset(write_tiny_dataset(tmp_path / "tiny.npz", per_object=12))
    result = ablate(
        data,
        tmp_path / "ablation",
        TrainConfig(epochs=1),
        rows=("vanilla", "ac_I"),
        base=PointNetConfig(**TINY),
        progress=False,
    )
    assert [r["name"] for r in result["rows"]] == ["vanilla", "ac_I"]
    assert result["rows"][0]["parameters"] < result["rows"][1]["parameters"]  # the T-Nets add weights
    expected = float((analytic_prediction(data.analytic_class[data.test]) == data.label[data.test]).mean())
    assert result["analytic"]["accuracy"] == pytest.approx(expected)
    table = (tmp_path / "ablation" / "ablation.md").read_text()
    assert "| 1 | none (vanilla) |" in table and "| 3 | A_c at I (3) |" in table and "analytic score alone" in table
    assert (tmp_path / "ablation" / "confusion_best.png").is_file()
    # A finished row is read back, not trained again (its checkpoint is not rewritten).
    checkpoint = tmp_path / "ablation" / "vanilla" / "checkpoint.pt"
    written = checkpoint.stat().st_mtime_ns
    again = ablate(
        data,
        tmp_path / "ablation",
        TrainConfig(epochs=1),
        rows=("vanilla",),
        base=PointNetConfig(**TINY),
        progress=False,
    )
    assert again["rows"][0]["test"] == result["rows"][0]["test"] and checkpoint.stat().st_mtime_ns == written


def test_config_overrides_come_inline_or_from_a_file(tmp_path: Path) -> None:
    long_inline = json.dumps({"note": "x" * 300, "dropout": 0.2})  # longer than a file name may be
    assert parse_config(long_inline)["dropout"] == 0.2
    path = tmp_path / "config.json"
    path.write_text(json.dumps({"dropout": 0.1}))
    assert parse_config(str(path)) == {"dropout": 0.1}
    assert parse_config(None) == {} and parse_config("") == {}
